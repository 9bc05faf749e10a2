// A terminal progress bar for training runs: steps, steps/s, ETA, latest success ratio
// and loss, redrawn in place on a terminal at most a few times a second. It also warns,
// on its own line, when an evaluation shows the policy collapsed to one constant action.
#pragma once

#include <cmath>
#include <cstdio>

#include "gcrl/algo/collapse_detector.hpp"
#include "gcrl/algo/status_line.hpp"
#include "gcrl/algo/training_events.hpp"

namespace gcrl::algo {

class ProgressBar {
 public:
  explicit ProgressBar(std::FILE* out = stderr, double seconds_between_draws = 0.25,
                       CollapseCriteria collapse = {})
      : line_(out, seconds_between_draws), collapse_(collapse) {}

  void on_progress(const ProgressEvent& event) {
    if (!line_.due(event.step >= event.total_steps)) return;
    const ProgressText text = progress_text(event);
    char success[32] = "  -  ";
    if (event.last_success_ratio >= 0) std::snprintf(success, sizeof success, "%.2f", event.last_success_ratio);
    line_.draw("[%s] %5.1f%% %9lld/%lld steps  %7.0f steps/s  ETA %s  success %s  loss %.4f", text.bar, text.percent,
               static_cast<long long>(event.step), static_cast<long long>(event.total_steps), text.steps_per_second,
               text.time_left, success, event.loss);
  }

  // One warning line per evaluation that shows a collapse; the bar resumes below it.
  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State&) {
    if (!collapsed(event.result, event.num_actions, collapse_)) return;
    line_.print_line("warning: policy collapsed at step %lld: action %d taken %.1f%% of the time, "
                     "entropy %.3f nats (uniform: %.3f)",
                     static_cast<long long>(event.step), event.result.top_action, 100 * event.result.top_action_share,
                     event.result.action_entropy, std::log(double(event.num_actions)));
  }

  void on_finish(const TrainingSummary&) { line_.finish(); }

 private:
  StatusLine line_;
  CollapseCriteria collapse_;
};

}  // namespace gcrl::algo
