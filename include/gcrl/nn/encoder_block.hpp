// A pre-LayerNorm self-attention block (Xiong et al. 2020; Vaswani et al. 2017 with the norm
// moved inside the residual branch):
//   h = x + dropout1(SelfAttention(LN1(x)))
//   y = h + dropout2(FF(LN2(h)))
// TransformerEncoderBlock<S, Config> is torch.nn.TransformerEncoderLayer(d_model, nhead,
// dim_feedforward, dropout, activation, batch_first=True, norm_first=True): the same tensor
// names (self_attn.in_proj_weight, …, linear1, linear2, norm1, norm2) and dropout positions
// (attention weights, dropout1, the FF hidden layer, dropout2). gpt_block.hpp gives the same
// block under a GPT's names. The mask passes through to the attention (key padding for a
// src_key_padding_mask, causal for a GPT).
//
//   TransformerEncoderBlock<float, TransformerConfig<8, 1, 32>> block(arena, "layer", rng);
//   const auto& y = block.forward(x, batch, mask, ws);   // x: (batch·T) × D, row b·T + t
//   block.backward(x, dy, ws, &dx);                      // dx may alias dy; grads accumulate
#pragma once

#include <string>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/attention.hpp"
#include "gcrl/nn/feed_forward.hpp"
#include "gcrl/nn/layer_norm.hpp"
#include "gcrl/nn/residual.hpp"
#include "gcrl/nn/transformer_config.hpp"

namespace gcrl::nn {

// nn.TransformerEncoderLayer's names.
struct EncoderLayerNames {
  static constexpr const char* attention = "self_attn";
  static constexpr AttentionNames attention_tensors{};
  static constexpr const char* norm1 = "norm1";
  static constexpr const char* norm2 = "norm2";
  static constexpr const char* linear1 = "linear1";
  static constexpr const char* linear2 = "linear2";
  static constexpr bool hidden_dropout = true;  // torch's `dropout` between the FF layers
};

template <class S, BlockConfig Config, class Names = EncoderLayerNames>
class PreNormSelfAttentionBlock {
 public:
  static constexpr int d_model = Config::d_model;
  static constexpr int heads = Config::heads;
  static constexpr int feed_forward = Config::feed_forward;
  using Act = typename Config::FeedForwardActivation;
  using Attention = MultiHeadAttention<S, d_model, heads>;
  using Ffn = FeedForward<S, d_model, feed_forward, Act>;
  using Norm = LayerNorm<S, d_model>;
  using Residual = ResidualDropout<S, d_model>;
  static constexpr std::size_t arena_size = Attention::arena_size + Ffn::arena_size + 2 * Norm::arena_size;

  struct Workspace {
    typename Norm::Workspace norm1, norm2;
    typename Attention::Workspace attention;
    typename Ffn::Workspace ffn;
    typename Residual::Workspace residual1, residual2;
    Rows<S, d_model> normed1;  // LN1(x)
    Rows<S, d_model> middle;   // h
    Rows<S, d_model> normed2;  // LN2(h)
    Rows<S, d_model> output;   // y
    Rows<S, d_model> d_normed, d_middle;  // backward
  };

  // Tensors "<name>.<sublayer>.…"; an empty name gives bare sublayer names.
  PreNormSelfAttentionBlock(ParameterArena<S>& arena, const std::string& name, Rng& rng)
      : self_attn(arena, prefix(name) + Names::attention, Names::attention_tensors, Config::dropout, rng.split()),
        ffn(arena, prefix(name) + Names::linear1, prefix(name) + Names::linear2,
            Names::hidden_dropout ? Config::dropout : 0.0, rng.split()),
        norm1(arena, prefix(name) + Names::norm1), norm2(arena, prefix(name) + Names::norm2),
        residual1_(Config::dropout, rng.split()), residual2_(Config::dropout, rng.split()) {}

  void init_default(Rng& rng) {
    self_attn.init_default(rng);
    ffn.init_default(rng);
    norm1.init_default();
    norm2.init_default();
  }

  // Training mode draws dropout masks; evaluation mode is deterministic.
  void set_training(bool training) {
    self_attn.set_training(training);
    ffn.set_training(training);
    residual1_.set_training(training);
    residual2_.set_training(training);
  }

  // Every dropout stream (for checkpoints, and for tests that replay a dropout mask).
  template <class F>
  void for_each_rng(F&& f) {
    f(self_attn.rng());
    f(ffn.rng());
    f(residual1_.rng());
    f(residual2_.rng());
  }

  // x: (batch·T) × D  →  ws.output: (batch·T) × D. The mask's arrays must live until the backward.
  const Rows<S, d_model>& forward(const Rows<S, d_model>& x, int batch, const AttentionMask& mask, Workspace& ws) {
    norm1.forward(x, ws.normed1, ws.norm1);
    residual1_.forward(x, self_attn.forward(ws.normed1, batch, mask, ws.attention), ws.middle, ws.residual1);
    norm2.forward(ws.middle, ws.normed2, ws.norm2);
    residual2_.forward(ws.middle, ffn.forward(ws.normed2, ws.ffn), ws.output, ws.residual2);
    return ws.output;
  }

  // After forward(x, …, ws). dy: (batch·T) × D  →  dx (skipped when null; may alias dy);
  // accumulates every parameter gradient.
  void backward(const Rows<S, d_model>& x, const Rows<S, d_model>& dy, Workspace& ws, Rows<S, d_model>* dx) {
    ffn.backward(ws.normed2, residual2_.backward(dy, ws.residual2), ws.ffn, &ws.d_normed);
    norm2.backward(ws.middle, ws.d_normed, ws.norm2, &ws.d_normed);
    ws.d_middle = dy + ws.d_normed;
    self_attn.backward(ws.normed1, residual1_.backward(ws.d_middle, ws.residual1), ws.attention, &ws.d_normed);
    norm1.backward(x, ws.d_normed, ws.norm1, dx ? &ws.d_normed : nullptr);
    if (dx) *dx = ws.d_middle + ws.d_normed;
  }

  Attention self_attn;
  Ffn ffn;
  Norm norm1;
  Norm norm2;

 private:
  static std::string prefix(const std::string& name) { return name.empty() ? name : name + "."; }
  Residual residual1_;
  Residual residual2_;
};

template <class S, BlockConfig Config>
using TransformerEncoderBlock = PreNormSelfAttentionBlock<S, Config, EncoderLayerNames>;

}  // namespace gcrl::nn
