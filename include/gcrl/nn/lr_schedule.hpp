// Learning-rate schedules: plain aggregates that map an optimizer step to a learning rate.
// `step` is 0-based: the index of the update about to be taken, which is exactly
// AdamOptimizer::steps() before step() is called, so a resumed run (steps restored from a
// checkpoint) continues on the same curve. Typical use, once per update:
//
//   apply_learning_rate(adam, schedule);   // lr for update number adam.steps()
//   adam.step(arena);
//
// Warm-up follows the Decision Transformer's LambdaLR, lr·min((step + 1)/W, 1): the first
// update already moves (lr/W) and update W − 1 is the first at the full rate. Cosine decay is
// PyTorch's CosineAnnealingLR closed form over the steps after the warm-up:
//   lr(step) = floor + (peak − floor)·(1 + cos(π·(step − W)/(T − W)))/2,  floor from step T on.
// (No AdamW hook was needed: AdamOptimizer::set_learning_rate existed; AdamW's decoupled decay
// p·(1 − lr·wd) uses the scheduled lr, as PyTorch's does under a scheduler.)
#pragma once

#include <algorithm>
#include <cmath>
#include <concepts>
#include <cstdint>
#include <numbers>
#include <string>

#include "gcrl/core/error.hpp"

namespace gcrl::nn {

template <class T>
concept LearningRateSchedule = requires(const T& schedule, std::int64_t step) {
  { schedule(step) } -> std::convertible_to<double>;
  schedule.validate();  // throws gcrl::Error for an invalid configuration
};

namespace detail {
[[noreturn]] inline void invalid_schedule(const char* schedule, const std::string& what) {
  throw Error(std::string("invalid learning-rate schedule (") + schedule + "): " + what);
}
// (step + 1)/W during the warm-up, 1 afterwards (and always 1 without a warm-up).
inline double warmup_factor(std::int64_t step, std::int64_t warmup_steps) {
  if (step >= warmup_steps) return 1.0;
  return double(std::max<std::int64_t>(step, 0) + 1) / double(warmup_steps);
}
}  // namespace detail

struct ConstantLearningRate {
  double learning_rate = 1e-3;

  double operator()(std::int64_t /*step*/) const { return learning_rate; }
  void validate() const {
    if (!(learning_rate >= 0)) detail::invalid_schedule("constant", "need learning_rate >= 0");
  }
};

// learning_rate · min((step + 1)/warmup_steps, 1)
struct LinearWarmup {
  double learning_rate = 1e-4;
  std::int64_t warmup_steps = 10000;

  double operator()(std::int64_t step) const { return learning_rate * detail::warmup_factor(step, warmup_steps); }
  void validate() const {
    if (!(learning_rate >= 0)) detail::invalid_schedule("linear warm-up", "need learning_rate >= 0");
    if (warmup_steps < 0)
      detail::invalid_schedule("linear warm-up", "need warmup_steps >= 0, found " + std::to_string(warmup_steps));
  }
};

// Linear warm-up to learning_rate over warmup_steps (none when 0), then a half cosine down to
// floor at total_steps, and floor from there on.
struct CosineDecay {
  double learning_rate = 1e-3;
  std::int64_t total_steps = 100000;
  std::int64_t warmup_steps = 0;
  double floor = 0.0;

  double operator()(std::int64_t step) const {
    if (step < warmup_steps) return learning_rate * detail::warmup_factor(step, warmup_steps);
    if (step >= total_steps) return floor;
    const double progress = double(step - warmup_steps) / double(total_steps - warmup_steps);
    return floor + (learning_rate - floor) * 0.5 * (1.0 + std::cos(std::numbers::pi * progress));
  }
  void validate() const {
    if (!(learning_rate >= 0)) detail::invalid_schedule("cosine", "need learning_rate >= 0");
    if (warmup_steps < 0)
      detail::invalid_schedule("cosine", "need warmup_steps >= 0, found " + std::to_string(warmup_steps));
    if (total_steps <= warmup_steps)
      detail::invalid_schedule("cosine", "need total_steps > warmup_steps, found total_steps " +
                                             std::to_string(total_steps) + ", warmup_steps " +
                                             std::to_string(warmup_steps));
    if (!(floor >= 0 && floor <= learning_rate))
      detail::invalid_schedule("cosine", "need 0 <= floor <= learning_rate, found floor " + std::to_string(floor) +
                                             ", learning_rate " + std::to_string(learning_rate));
  }
};

// Sets the optimizer's learning rate for its next update (number optimizer.steps()) and
// returns it. Works with any optimizer offering steps() and set_learning_rate(double).
template <class Optimizer, LearningRateSchedule Schedule>
double apply_learning_rate(Optimizer& optimizer, const Schedule& schedule) {
  schedule.validate();
  const double learning_rate = schedule(static_cast<std::int64_t>(optimizer.steps()));
  optimizer.set_learning_rate(learning_rate);
  return learning_rate;
}

}  // namespace gcrl::nn
