// Discretized<Env, Bins>: turns a continuous action box into Bins^action_dim discrete
// actions, as GCSL's DiscretizedActionEnv does (granularity 3 gives {-1, 0, +1} per axis on
// a [-1, 1] box). Each action dimension d takes the base-Bins digit (a / Bins^d) % Bins of
// the index a, mapped through linspace(action_low, action_high, Bins). For two dimensions
// this is the reference's order (index i gives (lin[i % 3], lin[i / 3])); for three or more
// the reference swaps dimensions 0 and 1, which only relabels the actions.
// Everything else (observations, goals, name) is forwarded to the wrapped environment.
#pragma once

#include <cassert>
#include <utility>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/goal_env.hpp"

namespace gcrl::env {

namespace detail {

constexpr long long integer_power(long long base, int exponent) {
  long long result = 1;
  for (int i = 0; i < exponent; ++i) result *= base;
  return result;
}

// The goal-space members, present only when the wrapped environment has goals.
template <class Env, bool HasGoals = GoalEnv<Env>>
struct DiscretizedGoalPart {};

template <class Env>
struct DiscretizedGoalPart<Env, true> {
  static constexpr int goal_dim = Env::goal_dim;
  static constexpr double success_threshold = Env::success_threshold;
  using Goal = typename Env::Goal;

  static Goal achieved_goal(const typename Env::Observation& observation) {
    return Env::achieved_goal(observation);
  }
  static double goal_distance(const Goal& achieved, const Goal& goal) {
    return static_cast<double>(Env::goal_distance(achieved, goal));
  }
};

}  // namespace detail

template <ContinuousActions Env, int Bins = 3>
  requires Environment<Env>
class Discretized : public detail::DiscretizedGoalPart<Env> {
  static_assert(Bins >= 2, "Discretized needs at least two values per action dimension");
  static_assert(detail::integer_power(Bins, Env::action_dim) <= (1LL << 30),
                "too many discrete actions for an int index");

 public:
  using Inner = Env;
  using Observation = typename Env::Observation;
  using Action = int;
  using ContinuousAction = typename Env::Action;

  static constexpr int obs_dim = Env::obs_dim;
  static constexpr int bins = Bins;
  static constexpr int continuous_action_dim = Env::action_dim;
  static constexpr int num_actions = static_cast<int>(detail::integer_power(Bins, Env::action_dim));

  Discretized() = default;
  explicit Discretized(Env env) : env_(std::move(env)) {}

  // The continuous action of discrete index a: dimension d takes digit (a / Bins^d) % Bins.
  static ContinuousAction continuous_action(int a) {
    assert(a >= 0 && a < num_actions);
    ContinuousAction action;
    for (int d = 0; d < continuous_action_dim; ++d) {
      const int digit = a % Bins;
      a /= Bins;
      action[d] = level(digit);
    }
    return action;
  }

  // linspace(action_low, action_high, Bins)[digit], exact at both ends.
  static constexpr double level(int digit) {
    if (digit == Bins - 1) return static_cast<double>(Env::action_high);
    const double low = Env::action_low;
    const double high = Env::action_high;
    return low + (high - low) * digit / (Bins - 1);
  }

  Observation reset(Rng& rng) { return env_.reset(rng); }
  StepResult<Observation> step(const Action& a) { return env_.step(continuous_action(a)); }

  auto sample_goal(Rng& rng)
    requires GoalEnv<Env>
  {
    return env_.sample_goal(rng);
  }

  const char* name() const
    requires requires(const Env& env) {
      { env.name() } -> std::convertible_to<const char*>;
    }
  {
    return env_.name();
  }

  Env& inner() { return env_; }
  const Env& inner() const { return env_; }

 private:
  Env env_;
};

}  // namespace gcrl::env
