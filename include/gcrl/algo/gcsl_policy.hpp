// What GCSL needs of a policy: compile-time dimensions matching the environment, a
// parameter arena (for the optimizer, target copies and checkpoints), a loss-and-gradient
// step on a relabelled batch (and the actions it predicted there), and acting on one
// (observation, goal) at a time (and, to check that the policy uses its goal, the same
// decision toward another goal).
#pragma once

#include <concepts>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/predicted_actions.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/core/action_mode.hpp"

namespace gcrl::algo {

template <class P>
concept GcslPolicy = requires(P policy, const P& const_policy, const typename P::Batch& batch, Rng& rng,
                              const Vec<double, P::obs_dim>& observation, const Vec<double, P::goal_dim>& goal,
                              ActionMode mode) {
  typename P::Scalar;
  { P::obs_dim } -> std::convertible_to<int>;
  { P::goal_dim } -> std::convertible_to<int>;
  { P::num_actions } -> std::convertible_to<int>;
  { P::needs_trajectories } -> std::convertible_to<bool>;
  { policy.parameters() } -> std::same_as<ParameterArena<typename P::Scalar>&>;
  { const_policy.parameters() } -> std::same_as<const ParameterArena<typename P::Scalar>&>;
  { policy.accumulate_gradients(batch) } -> std::convertible_to<double>;
  // what that step predicted, for the training-side collapse statistics
  { const_policy.batch_predictions() } -> std::convertible_to<const PredictedActions<P::num_actions>&>;
  { policy.reset_episode() };
  { policy.act(observation, goal, mode, rng) } -> std::same_as<int>;
  { policy.logits(observation, goal) };
  { policy.logits_with_goal(goal) };  // the last logits() call's context toward another goal
};

// A policy that fits an environment: same dimensions, same number of discrete actions.
template <class P, class Env>
concept GcslPolicyFor = GcslPolicy<P> && env::DiscreteGoalEnv<Env> && P::obs_dim == Env::obs_dim &&
                        P::goal_dim == Env::goal_dim && P::num_actions == Env::num_actions;

}  // namespace gcrl::algo
