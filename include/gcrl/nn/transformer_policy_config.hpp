// Compile-time configuration of the report's transformer GCSL policies (transformer_policy.hpp)
// and the named presets of its variants (reference/gcsl_and_report_code.md §2):
//
//   Decoding::Sequence     state tokens of s_0..s_k plus the goal token, encoder + decoder, one
//                          learned query decodes a_k (the final model, "Fig. 10")
//   Decoding::Constrained  only s_k and the goal token, one action decoded ("Fig. 9")
//   Decoding::Full         a causal GPT over [goal, s_0..s_k, action queries k..g−1] that decodes
//                          every action up to the goal state ("Fig. A.19")
//   FullLayout             where full decoding puts the goal token: GoalFirst (slot 0, so every
//                          query sees it) or GoalLast (the reference code's order, reference §2.7:
//                          after the queries, where the causal mask hides it from all of them)
//   GoalMixing             how the goal token enters the state tokens before the encoder:
//                          Base (only its own slot), Concat, Film (residual, eq. 24), Gated
//                          (eqs. 25–26)
//   VicReg                 loss 10·CE + 10·variance + 1·covariance on the 64-d expander of the
//                          decoded token (eqs. 29–31)
//   Positional             on the state tokens: None (the report's final "noPos"), Learned,
//                          Sinusoidal; the goal token never gets one
//
//   using MyConfig = TransformerPolicyConfig<SmallTransformer, Decoding::Sequence, GoalMixing::Gated, true>;
//   TransformerPolicy<float, MyEnv, MyConfig> policy(rng);
// The EMA target network ("TGT") wraps any policy: target_network_policy.hpp.
#pragma once

#include "gcrl/nn/positional_encoding.hpp"
#include "gcrl/nn/transformer_config.hpp"

namespace gcrl::nn {

enum class Decoding { Sequence, Constrained, Full };
enum class GoalMixing { Base, Concat, Film, Gated };
enum class FullLayout { GoalFirst, GoalLast };

// The report's sizes (§2.2): S is the benchmark model, L the larger one.
using SmallTransformer = TransformerConfig<8, 1, 32, ReLU, 2, 0.1>;
using LargeTransformer = TransformerConfig<32, 1, 128, ReLU, 4, 0.1>;

template <BlockConfig Blocks, Decoding D = Decoding::Sequence, GoalMixing Mixing = GoalMixing::Gated,
          bool VicReg = false, Positional Pos = Positional::None, int MaxHistory = 50>
struct TransformerPolicyConfig {
  using BlockSettings = Blocks;
  static constexpr Decoding decoding = D;
  static constexpr GoalMixing goal_mixing = Mixing;
  static constexpr bool vicreg = VicReg;
  static constexpr Positional positional = Pos;
  static constexpr int max_history = MaxHistory;  // observations an episode's history keeps
  static constexpr FullLayout full_layout = FullLayout::GoalFirst;  // derive to override (Full only)
  static constexpr int goal_mlp_hidden1 = 400;    // MLP_g(obs, goal): → 400 → 300 → d_model
  static constexpr int goal_mlp_hidden2 = 300;
  static_assert(MaxHistory >= 2);
};

// The presets `gcsl --policy` names (each also with "+vr"; "+tgt" wraps it).
namespace presets {
template <bool VicReg = false>
using FullS = TransformerPolicyConfig<SmallTransformer, Decoding::Full, GoalMixing::Base, VicReg>;
template <bool VicReg = false>
using FullL = TransformerPolicyConfig<LargeTransformer, Decoding::Full, GoalMixing::Base, VicReg>;
// Full decoding in the reference code's token order: no action query can see the goal.
template <bool VicReg = false>
struct FullSGoalLast : FullS<VicReg> {
  static constexpr FullLayout full_layout = FullLayout::GoalLast;
};
template <bool VicReg = false>
struct FullLGoalLast : FullL<VicReg> {
  static constexpr FullLayout full_layout = FullLayout::GoalLast;
};
template <bool VicReg = false>
using Constrained = TransformerPolicyConfig<SmallTransformer, Decoding::Constrained, GoalMixing::Base, VicReg>;
template <bool VicReg = false>
using Base = TransformerPolicyConfig<SmallTransformer, Decoding::Sequence, GoalMixing::Base, VicReg>;
template <bool VicReg = false>
using Concat = TransformerPolicyConfig<SmallTransformer, Decoding::Sequence, GoalMixing::Concat, VicReg>;
template <bool VicReg = false>
using Film = TransformerPolicyConfig<SmallTransformer, Decoding::Sequence, GoalMixing::Film, VicReg>;
template <bool VicReg = false>
using Gated = TransformerPolicyConfig<SmallTransformer, Decoding::Sequence, GoalMixing::Gated, VicReg>;
}  // namespace presets

}  // namespace gcrl::nn
