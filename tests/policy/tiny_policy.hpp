// The small transformer policy the policy tests share: a 3-d observation, a 2-d goal,
// 4 actions, d_model 8 with 2 heads, and no dropout, so finite differences and PyTorch see one
// deterministic function.
#pragma once

#include "gcrl/nn/transformer_policy_config.hpp"

namespace gcrl::testing {

// The policy needs only the environment's dimensions.
struct TinyEnv {
  static constexpr int obs_dim = 3;
  static constexpr int goal_dim = 2;
  static constexpr int num_actions = 4;
};

using TinyBlocks = nn::TransformerConfig<8, 2, 12, nn::ReLU, 2, 0.0>;
template <nn::Decoding D, nn::GoalMixing M, bool VicReg, nn::Positional P = nn::Positional::None>
struct TinyConfig : nn::TransformerPolicyConfig<TinyBlocks, D, M, VicReg, P, 8> {
  static constexpr int goal_mlp_hidden1 = 10;
  static constexpr int goal_mlp_hidden2 = 9;
};

// Full decoding in the reference code's order (the goal token after the action queries).
template <bool VicReg>
struct TinyFullGoalLast : TinyConfig<nn::Decoding::Full, nn::GoalMixing::Base, VicReg> {
  static constexpr nn::FullLayout full_layout = nn::FullLayout::GoalLast;
};

}  // namespace gcrl::testing
