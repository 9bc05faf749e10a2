// A terminal progress bar for training runs: steps, steps/s, ETA, latest success ratio
// and loss, redrawn in place on a terminal at most a few times a second. It also warns,
// on its own line, when an evaluation shows the policy collapsed to one constant action.
#pragma once

#include <chrono>
#include <cmath>
#include <cstdio>

#include <unistd.h>

#include "gcrl/algo/collapse_detector.hpp"
#include "gcrl/algo/training_events.hpp"

namespace gcrl::algo {

class ProgressBar {
 public:
  explicit ProgressBar(std::FILE* out = stderr, double seconds_between_draws = 0.25,
                       CollapseCriteria collapse = {})
      : out_(out), interval_(seconds_between_draws), interactive_(isatty(fileno(out)) != 0),
        collapse_(collapse) {}

  void on_progress(const ProgressEvent& event) {
    const auto now = std::chrono::steady_clock::now();
    // Off a terminal (a log file), draw a line every ~10 s instead of redrawing in place.
    const double interval = interactive_ ? interval_ : 10.0;
    if (drawn_ && std::chrono::duration<double>(now - last_draw_).count() < interval && event.step < event.total_steps)
      return;
    last_draw_ = now;
    drawn_ = true;
    const double fraction = event.total_steps > 0 ? double(event.step) / double(event.total_steps) : 1.0;
    const double rate = event.session_seconds > 0
                            ? double(event.step - event.session_start_step) / event.session_seconds
                            : 0.0;
    const double eta = rate > 0 ? double(event.total_steps - event.step) / rate : 0.0;
    constexpr int width = 28;
    char bar[width + 1];
    const int filled = static_cast<int>(fraction * width);
    for (int i = 0; i < width; ++i) bar[i] = i < filled ? '#' : '.';
    bar[width] = '\0';
    char success[32] = "  -  ";
    if (event.last_success_ratio >= 0) std::snprintf(success, sizeof success, "%.2f", event.last_success_ratio);
    std::fprintf(out_, "%s[%s] %5.1f%% %9lld/%lld steps  %7.0f steps/s  ETA %s  success %s  loss %.4f%s",
                 interactive_ ? "\r" : "", bar, 100 * fraction, static_cast<long long>(event.step),
                 static_cast<long long>(event.total_steps), rate, duration(eta).text, success, event.loss,
                 interactive_ ? "\x1b[K" : "\n");
    mid_line_ = interactive_;
    std::fflush(out_);
  }

  // One warning line per evaluation that shows a collapse; the bar resumes below it.
  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State&) {
    if (!collapsed(event.result, event.num_actions, collapse_)) return;
    std::fprintf(out_, "%swarning: policy collapsed at step %lld: action %d taken %.1f%% of the time, "
                 "entropy %.3f nats (uniform: %.3f)\n",
                 mid_line_ ? "\n" : "", static_cast<long long>(event.step), event.result.top_action,
                 100 * event.result.top_action_share, event.result.action_entropy,
                 std::log(double(event.num_actions)));
    mid_line_ = false;
    std::fflush(out_);
  }

  void on_finish(const TrainingSummary&) {
    if (mid_line_) std::fputc('\n', out_);
    mid_line_ = false;
  }

 private:
  struct Text {
    char text[48];
  };
  static Text duration(double seconds) {
    Text t{};
    const auto s = static_cast<long long>(seconds + 0.5);
    if (s >= 3600)
      std::snprintf(t.text, sizeof t.text, "%lldh%02lldm", s / 3600, (s / 60) % 60);
    else
      std::snprintf(t.text, sizeof t.text, "%2lldm%02llds", s / 60, s % 60);
    return t;
  }

  std::FILE* out_;
  double interval_;
  bool interactive_;
  CollapseCriteria collapse_;
  bool drawn_ = false;
  bool mid_line_ = false;  // the cursor sits at the end of an in-place bar
  std::chrono::steady_clock::time_point last_draw_{};
};

}  // namespace gcrl::algo
