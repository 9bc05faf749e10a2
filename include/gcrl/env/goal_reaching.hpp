// GoalReaching<Env>: a GoalEnv as a plain sparse-reward Environment, for the algorithms that
// know nothing of goals (PPO, SAC). Each episode draws its goal with sample_goal after the
// reset; the observation is (Env's observation, goal); a step earns 1 and ends the episode
// (terminated) when the achieved goal comes within success_threshold of the goal, and 0
// otherwise; the episode is truncated after max_steps steps (GCSL's horizon, 50, by default)
// or when Env truncates it. So success here means reaching the goal at any step of the
// episode, where GCSL's evaluation asks for the last state to be there.
#pragma once

#include <utility>

#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/goal_env.hpp"

namespace gcrl::env {

template <GoalEnv Env>
class GoalReaching : public ActionSpaceOf<Env> {
 public:
  using Inner = Env;
  using Goal = typename Env::Goal;
  using Action = typename Env::Action;
  static constexpr int obs_dim = Env::obs_dim + Env::goal_dim;
  using Observation = Vec<double, obs_dim>;
  static constexpr int default_max_steps = 50;

  explicit GoalReaching(Env env = Env{}, int max_steps = default_max_steps)
      : env_(std::move(env)), max_steps_(max_steps) {
    if (max_steps < 1) throw Error("GoalReaching: max_steps must be at least 1");
  }

  Observation reset(Rng& rng) {
    const auto observation = env_.reset(rng);
    goal_ = env_.sample_goal(rng);
    steps_ = 0;
    succeeded_ = false;
    return observe(observation);
  }

  StepResult<Observation> step(const Action& action) {
    auto inner = env_.step(action);
    ++steps_;
    succeeded_ = Env::goal_distance(Env::achieved_goal(inner.observation), goal_) < Env::success_threshold;
    StepResult<Observation> result;
    result.observation = observe(inner.observation);
    result.reward = succeeded_ ? 1.0 : 0.0;
    result.terminated = succeeded_ || inner.terminated;
    result.truncated = !result.terminated && (inner.truncated || steps_ >= max_steps_);
    return result;
  }

  // The split of an observation of this wrapper into Env's observation and the goal.
  static typename Env::Observation inner_observation(const Observation& observation) {
    return observation.template head<Env::obs_dim>();
  }
  static Goal goal_of(const Observation& observation) { return observation.template tail<Env::goal_dim>(); }

  bool last_step_succeeded() const { return succeeded_; }
  const Goal& goal() const { return goal_; }
  int max_steps() const { return max_steps_; }
  const char* name() const { return env_.name(); }
  Env& inner() { return env_; }

 private:
  Observation observe(const typename Env::Observation& observation) const {
    Observation joined;
    joined << observation, goal_;
    return joined;
  }

  Env env_;
  int max_steps_;
  Goal goal_ = Goal::Zero();
  int steps_ = 0;
  bool succeeded_ = false;
};

}  // namespace gcrl::env
