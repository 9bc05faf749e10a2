// Compile-time configuration of the transformer blocks and stacks (encoder_block.hpp,
// decoder_block.hpp, gpt_block.hpp, encoder_stack.hpp, decoder_stack.hpp): width, heads,
// feed-forward width, its activation, depth and dropout are all known to the compiler, so
// every activation buffer has a fixed number of columns and no choice is made at run time.
//
//   using S8 = TransformerConfig<8, 1, 32, ReLU, 2, 0.1>;   // the report's S size (§2.2)
//   TransformerEncoder<float, S8> encoder(arena, "encoder", rng);
//
// Any struct with the same static members satisfies BlockConfig.
#pragma once

#include "gcrl/nn/activations.hpp"

namespace gcrl::nn {

template <int DModel, int Heads, int FeedForward, Activation Act = ReLU, int Layers = 1, double Dropout = 0.0>
struct TransformerConfig {
  static constexpr int d_model = DModel;
  static constexpr int heads = Heads;
  static constexpr int feed_forward = FeedForward;  // torch's dim_feedforward
  static constexpr int layers = Layers;             // blocks in a stack
  static constexpr double dropout = Dropout;        // torch's dropout: attention weights, residuals, FF hidden
  using FeedForwardActivation = Act;
};

template <class C>
concept BlockConfig = requires {
  requires C::d_model >= 1 && C::heads >= 1 && C::d_model % C::heads == 0;
  requires C::feed_forward >= 1 && C::layers >= 0;
  requires C::dropout >= 0.0 && C::dropout < 1.0;
  requires Activation<typename C::FeedForwardActivation>;
};

}  // namespace gcrl::nn
