// Acting for an MlpPolicy from a reduced-precision copy of its network (Bf16Mlp, Int8Mlp):
// logits(obs, goal) and act() as the policy's own. The copy is a snapshot: call sync(policy)
// after every weight update, else it acts with stale weights. Nothing allocates per call.
#pragma once

#include "gcrl/core/action_mode.hpp"
#include "gcrl/core/categorical.hpp"
#include "gcrl/core/random.hpp"

namespace gcrl::nn {

template <class Policy, class NetworkCopy>
class ActingCopy {
 public:
  using Logits = typename Policy::Logits;
  explicit ActingCopy(const Policy& policy) : network_(policy.network()) {}
  void sync(const Policy& policy) noexcept { network_.sync(policy.network()); }

  template <class ObsVec, class GoalVec>
  const Logits& logits(const ObsVec& observation, const GoalVec& goal) noexcept {
    alignas(64) float input[Policy::input_dim];
    for (int i = 0; i < Policy::obs_dim; ++i) input[i] = float(observation[i]);
    for (int i = 0; i < Policy::goal_dim; ++i) input[Policy::obs_dim + i] = float(goal[i]);
    const float* out = network_.forward(input);
    for (int a = 0; a < Policy::num_actions; ++a) logits_[a] = out[a];
    return logits_;
  }

  template <class ObsVec, class GoalVec>
  int act(const ObsVec& observation, const GoalVec& goal, ActionMode mode, Rng& rng) {
    return select_action(logits(observation, goal), mode, rng);
  }

 private:
  NetworkCopy network_;
  Logits logits_;
};

}  // namespace gcrl::nn
