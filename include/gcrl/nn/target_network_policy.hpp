// "TGT" (the report's §2.5): an EMA copy of a policy acts in the environment, for collection and
// evaluation, while the online copy learns. After every optimizer step of the online weights,
// θ_target ← τ·θ_target + (1 − τ)·θ_online with τ = 0.99; the target gives no loss targets
// (the buffer's actions stay the labels). Works for any GCSL policy:
//   TargetNetworkPolicy<TransformerPolicy<float, Env, presets::Gated<true>>> policy(rng);
// parameters() are the online weights (what the optimizer steps); target_parameters() the
// acting ones (checkpointed with the run).
#pragma once

#include "gcrl/core/action_mode.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/nn/ema.hpp"

namespace gcrl::nn {

template <class Policy>
class TargetNetworkPolicy {
 public:
  using Scalar = typename Policy::Scalar;
  using Batch = typename Policy::Batch;
  static constexpr int obs_dim = Policy::obs_dim;
  static constexpr int goal_dim = Policy::goal_dim;
  static constexpr int num_actions = Policy::num_actions;
  static constexpr bool needs_trajectories = Policy::needs_trajectories;
  static constexpr double default_momentum = 0.99;  // τ, the report's polyak_momentum

  explicit TargetNetworkPolicy(Rng& rng, double momentum = default_momentum)
      : online_(rng), target_(rng), momentum_(momentum) {
    target_.parameters().copy_values_from(online_.parameters());
  }

  ParameterArena<Scalar>& parameters() { return online_.parameters(); }
  const ParameterArena<Scalar>& parameters() const { return online_.parameters(); }
  ParameterArena<Scalar>& target_parameters() { return target_.parameters(); }
  const ParameterArena<Scalar>& target_parameters() const { return target_.parameters(); }
  Policy& online() { return online_; }
  Policy& target() { return target_; }
  double momentum() const { return momentum_; }

  auto accumulate_gradients(const Batch& batch) { return online_.accumulate_gradients(batch); }
  const auto& batch_predictions() const { return online_.batch_predictions(); }
  void after_optimizer_step() { ema_update(target_.parameters(), online_.parameters(), momentum_); }

  // Only the online copy draws dropout masks (the target always acts in evaluation mode).
  template <class F>
  void for_each_rng(F&& f) {
    if constexpr (requires { online_.for_each_rng(f); }) online_.for_each_rng(f);
  }

  void reset_episode() { target_.reset_episode(); }
  template <class ObsVec, class GoalVec>
  const auto& logits(const ObsVec& observation, const GoalVec& goal) {
    return target_.logits(observation, goal);
  }
  template <class GoalVec>
  const auto& logits_with_goal(const GoalVec& goal) {
    return target_.logits_with_goal(goal);
  }
  template <class ObsVec, class GoalVec>
  int act(const ObsVec& observation, const GoalVec& goal, ActionMode mode, Rng& rng) {
    return target_.act(observation, goal, mode, rng);
  }

 private:
  Policy online_;
  Policy target_;
  double momentum_;
};

}  // namespace gcrl::nn
