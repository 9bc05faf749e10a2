// The events a training run reports to its observer, and `Observers`, which fans them out
// to several. An observer implements only the events it wants; the calls resolve at
// compile time (no virtual dispatch), and algorithms never print by themselves.
#pragma once

#include <cstdint>
#include <string>
#include <tuple>

#include "gcrl/algo/evaluate.hpp"

namespace gcrl::algo {

struct ProgressEvent {
  std::int64_t step = 0;            // environment steps so far
  std::int64_t total_steps = 0;
  std::int64_t episodes = 0;
  std::int64_t gradient_steps = 0;
  double loss = 0.0;                // mean training loss over the last episode's updates
  double wall_seconds = 0.0;        // since the run began, earlier sessions of a resumed run included
  double session_seconds = 0.0;     // since this process began training
  std::int64_t session_start_step = 0;
  double last_success_ratio = -1.0; // of the latest evaluation (-1: none yet)
};

struct EvaluationEvent {
  std::int64_t step = 0;
  std::int64_t gradient_steps = 0;
  EvaluationResult result;
  double loss = 0.0;                // mean training loss since the previous evaluation (0 before any update)
  double wall_seconds = 0.0;
  int num_actions = 0;              // of the environment (0: unknown); the collapse check needs it
  // Means over the gradient steps since the previous evaluation (0 before any update): the
  // distinct actions each training batch's argmax predicted, and the most predicted one's share.
  double batch_distinct_actions = 0.0;
  double batch_top_action_share = 0.0;
};

struct TrainingSummary {
  std::string env;
  std::string policy;
  std::uint64_t seed = 0;
  std::int64_t steps = 0;
  std::int64_t gradient_steps = 0;
  EvaluationResult final_evaluation;
  double wall_seconds = 0.0;
  double train_steps_per_second = 0.0;   // gradient steps per second of training-loop time
  double env_steps_per_second = 0.0;     // environment steps per second of wall-clock
};

template <class O>
void notify_progress(O& observer, const ProgressEvent& event) {
  if constexpr (requires { observer.on_progress(event); }) observer.on_progress(event);
}
// `state` offers save(path): a checkpoint writer saves the whole run through it.
template <class O, class State>
void notify_evaluation(O& observer, const EvaluationEvent& event, const State& state) {
  if constexpr (requires { observer.on_evaluation(event, state); }) observer.on_evaluation(event, state);
}
template <class O>
void notify_finish(O& observer, const TrainingSummary& summary) {
  if constexpr (requires { observer.on_finish(summary); }) observer.on_finish(summary);
}

// Fans every event out to each of the observers, in order.
template <class... Each>
class Observers {
 public:
  explicit Observers(Each&... observers) : observers_(observers...) {}
  void on_progress(const ProgressEvent& event) {
    std::apply([&](auto&... o) { (notify_progress(o, event), ...); }, observers_);
  }
  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State& state) {
    std::apply([&](auto&... o) { (notify_evaluation(o, event, state), ...); }, observers_);
  }
  void on_finish(const TrainingSummary& summary) {
    std::apply([&](auto&... o) { (notify_finish(o, summary), ...); }, observers_);
  }

 private:
  std::tuple<Each&...> observers_;
};

// An observer that ignores everything.
struct NoObserver {};

}  // namespace gcrl::algo
