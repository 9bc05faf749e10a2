// GCSL's goal-conditioned lunar lander (Ghosh et al., "Learning to Reach Goals via Iterated
// Supervised Learning", env `lunar`; reference box2d_envs.md §2 and gcsl_and_report_code.md §1.2).
//
// The physics is LunarLander with flat terrain (every chunk at the pad height, the ground at
// 0.99 · 13.33 / 4 = 3.30 m), the lander starting at the top centre with the usual ±1000 N push.
// Each action (Discrete(4): no-op, left, main, right) is repeated frame_skip = 2 times. The inner
// reward and termination are ignored: reward is 0, nothing terminates, the lander keeps going
// after a crash or a rest, and the episode is truncated after 50 steps (GCSL's horizon).
//
// Goal space (5) = observation dims [0, 1, 4, 6, 7]: x, y, angle and both leg contacts. A goal
// is x ~ 0.3 N(0, 1) at ground level (y = 0); half the time landed (contacts 1, angle 0), half
// the time airborne (contacts 0, angle 0.2 N(0, 1)). Success is the (x, y) distance only
// below 0.08 (0.8 m in x); angle and contacts condition the policy but are not tested.
#pragma once

#include <array>
#include <cassert>
#include <cmath>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/lunar_lander.hpp"

namespace gcrl::env {

class LunarGoal {
 public:
  using Inner = LunarLander<LanderActions::Discrete, LanderTerrain::Flat>;
  static constexpr int obs_dim = Inner::obs_dim;
  static constexpr int goal_dim = 5;
  static constexpr int num_actions = Inner::num_actions;
  static constexpr double success_threshold = 0.08;
  static constexpr int frame_skip = 2;
  static constexpr int max_episode_steps = 50;
  static constexpr std::array<int, goal_dim> goal_observation_dims = {0, 1, 4, 6, 7};

  // Goal sampling of the reference (sample_goal in gcsl/envs/lunarlander.py).
  static constexpr double goal_x_stddev = 0.3;
  static constexpr double airborne_goal_probability = 0.5;
  static constexpr double airborne_angle_stddev = 0.2;

  using Observation = Inner::Observation;
  using Goal = Vec<double, goal_dim>;
  using Action = int;

  LunarGoal() = default;
  explicit LunarGoal(const LunarLanderConfig& config) : inner_(config) {}

  static constexpr const char* env_name() { return "lunar"; }
  const char* name() const { return env_name(); }

  Observation reset(Rng& rng) {
    elapsed_steps_ = 0;
    return inner_.reset(rng);
  }

  StepResult<Observation> step(Action action) {
    assert(action >= 0 && action < num_actions);
    Observation observation = inner_.step(action).observation;
    for (int i = 1; i < frame_skip; ++i) observation = inner_.step(action).observation;
    ++elapsed_steps_;
    return {observation, 0.0, false, elapsed_steps_ >= max_episode_steps};
  }

  // The reference perturbs all of dims 2..5 of the airborne goal state, but only the angle
  // survives the projection to goal space, so only the angle is drawn here.
  Goal sample_goal(Rng& rng) const {
    Goal goal = Goal::Zero();
    goal[0] = goal_x_stddev * rng.normal();
    if (rng.uniform() > 1.0 - airborne_goal_probability) {
      goal[2] = airborne_angle_stddev * rng.normal();  // contacts stay 0
    } else {
      goal[3] = goal[4] = 1.0;  // landed on both legs, upright
    }
    return goal;
  }

  static Goal achieved_goal(const Observation& s) {
    Goal goal;
    for (int i = 0; i < goal_dim; ++i) goal[i] = s[goal_observation_dims[std::size_t(i)]];
    return goal;
  }
  // Euclidean distance on (x, y) only.
  static double goal_distance(const Goal& achieved, const Goal& goal) {
    return std::hypot(achieved[0] - goal[0], achieved[1] - goal[1]);
  }
  // The reference's `landed` diagnostic: both legs on the ground.
  static bool landed(const Observation& s) { return s[6] == 1.0 && s[7] == 1.0; }

  int elapsed_steps() const { return elapsed_steps_; }
  Inner& inner() { return inner_; }
  const Inner& inner() const { return inner_; }

 private:
  Inner inner_;
  int elapsed_steps_ = 0;
};

static_assert(DiscreteGoalEnv<LunarGoal>);

}  // namespace gcrl::env
