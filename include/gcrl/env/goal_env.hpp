// The GoalEnv concept: an Environment with goals, after Gymnasium-Robotics' goal
// environments. φ = achieved_goal maps an observation to the goal space; success is
// goal_distance(achieved_goal(obs), goal) < success_threshold.
#pragma once

#include <concepts>

#include "gcrl/env/environment.hpp"

namespace gcrl::env {

template <class E>
concept GoalEnv = Environment<E> &&
    requires(E env, const E& const_env, Rng& rng, const typename E::Observation& observation,
             const typename E::Goal& goal) {
      { E::goal_dim } -> std::convertible_to<int>;
      requires std::same_as<typename E::Goal, Vec<double, E::goal_dim>>;
      { E::success_threshold } -> std::convertible_to<double>;
      { env.sample_goal(rng) } -> std::same_as<typename E::Goal>;
      { E::achieved_goal(observation) } -> std::same_as<typename E::Goal>;
      { E::goal_distance(goal, goal) } -> std::convertible_to<double>;
      { const_env.name() } -> std::convertible_to<const char*>;
    };

template <class E>
concept DiscreteGoalEnv = GoalEnv<E> && DiscreteActions<E>;

}  // namespace gcrl::env
