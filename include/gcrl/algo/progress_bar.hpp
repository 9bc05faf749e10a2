// A terminal progress bar for training runs: steps, steps/s, ETA, latest success ratio
// and loss, redrawn in place on a terminal at most a few times a second. It also warns,
// on its own line, when an evaluation shows the policy collapsed to one constant action or
// acting regardless of its goal.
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

  // One warning line per evaluation that shows a collapse or a goal ignored; the bar resumes
  // below it. A policy not trained yet is not judged: it acts as initialised (untrained
  // transformers measured 0-1.2% goal sensitivity, docs/results.md).
  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State&) {
    if (event.gradient_steps == 0) return;
    const auto step = static_cast<long long>(event.step);
    if (collapsed(event.result, event.num_actions, collapse_))
      line_.print_line("warning: policy collapsed at step %lld: action %d taken %.1f%% of the time, "
                       "entropy %.3f nats (uniform: %.3f)",
                       step, event.result.top_action, 100 * event.result.top_action_share, event.result.action_entropy,
                       std::log(double(event.num_actions)));
    else if (ignores_goal(event.result, event.num_actions, collapse_))
      line_.print_line("warning: policy ignores its goal at step %lld: another goal changes %.1f%% of its actions",
                       step, 100 * event.result.goal_sensitivity);
  }

  void on_finish(const TrainingSummary&) { line_.finish(); }

 private:
  StatusLine line_;
  CollapseCriteria collapse_;
};

}  // namespace gcrl::algo
