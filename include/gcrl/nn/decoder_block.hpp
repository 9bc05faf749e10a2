// A pre-LayerNorm decoder block, torch.nn.TransformerDecoderLayer(d_model, nhead,
// dim_feedforward, dropout, activation, batch_first=True, norm_first=True):
//   h1 = x  + dropout1(SelfAttention(LN1(x)))                      (self_attn, tgt mask)
//   h2 = h1 + dropout2(CrossAttention(LN2(h1), memory))            (multihead_attn, memory mask)
//   y  = h2 + dropout3(FF(LN3(h2)))                                (linear1, linear2)
// with torch's names (self_attn.*, multihead_attn.*, linear1, linear2, norm1, norm2, norm3).
// The memory (the encoder's output) is used as it is: torch does not normalise it here.
//
//   const auto& y = block.forward(x, memory, batch, tgt_mask, memory_mask, ws);
//   block.backward(x, memory, dy, ws, &dx, &dmemory);   // dx may alias dy; dmemory ACCUMULATES
// The memory gradient accumulates (+=) because one memory feeds every block of a stack.
#pragma once

#include <cassert>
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

template <class S, BlockConfig Config>
class TransformerDecoderBlock {
 public:
  static constexpr int d_model = Config::d_model;
  static constexpr int heads = Config::heads;
  static constexpr int feed_forward = Config::feed_forward;
  using Act = typename Config::FeedForwardActivation;
  using Attention = MultiHeadAttention<S, d_model, heads>;
  using Ffn = FeedForward<S, d_model, feed_forward, Act>;
  using Norm = LayerNorm<S, d_model>;
  using Residual = ResidualDropout<S, d_model>;
  static constexpr std::size_t arena_size = 2 * Attention::arena_size + Ffn::arena_size + 3 * Norm::arena_size;

  struct Workspace {
    typename Norm::Workspace norm1, norm2, norm3;
    typename Attention::Workspace self_attention, cross_attention;
    typename Ffn::Workspace ffn;
    typename Residual::Workspace residual1, residual2, residual3;
    Rows<S, d_model> normed1, middle1, normed2, middle2, normed3, output;
    Rows<S, d_model> d_normed, d_middle1, d_middle2, d_memory;  // backward
  };

  TransformerDecoderBlock(ParameterArena<S>& arena, const std::string& name, Rng& rng)
      : self_attn(arena, prefix(name) + "self_attn", Config::dropout, rng.split()),
        multihead_attn(arena, prefix(name) + "multihead_attn", Config::dropout, rng.split()),
        ffn(arena, prefix(name) + "linear1", prefix(name) + "linear2", Config::dropout, rng.split()),
        norm1(arena, prefix(name) + "norm1"), norm2(arena, prefix(name) + "norm2"),
        norm3(arena, prefix(name) + "norm3"), residual1_(Config::dropout, rng.split()),
        residual2_(Config::dropout, rng.split()), residual3_(Config::dropout, rng.split()) {}

  void init_default(Rng& rng) {
    self_attn.init_default(rng);
    multihead_attn.init_default(rng);
    ffn.init_default(rng);
    norm1.init_default();
    norm2.init_default();
    norm3.init_default();
  }

  void set_training(bool training) {
    self_attn.set_training(training);
    multihead_attn.set_training(training);
    ffn.set_training(training);
    residual1_.set_training(training);
    residual2_.set_training(training);
    residual3_.set_training(training);
  }

  // Every dropout stream (for checkpoints, and for tests that replay a dropout mask).
  template <class F>
  void for_each_rng(F&& f) {
    f(self_attn.rng());
    f(multihead_attn.rng());
    f(ffn.rng());
    f(residual1_.rng());
    f(residual2_.rng());
    f(residual3_.rng());
  }

  // x: (batch·Tq) × D, memory: (batch·Tk) × D  →  ws.output: (batch·Tq) × D.
  // tgt_mask: Tq × Tq (self-attention), memory_mask: Tq × Tk (cross-attention).
  const Rows<S, d_model>& forward(const Rows<S, d_model>& x, const Rows<S, d_model>& memory, int batch,
                                  const AttentionMask& tgt_mask, const AttentionMask& memory_mask, Workspace& ws) {
    norm1.forward(x, ws.normed1, ws.norm1);
    residual1_.forward(x, self_attn.forward(ws.normed1, batch, tgt_mask, ws.self_attention), ws.middle1,
                       ws.residual1);
    norm2.forward(ws.middle1, ws.normed2, ws.norm2);
    residual2_.forward(ws.middle1, multihead_attn.forward(ws.normed2, memory, batch, memory_mask, ws.cross_attention),
                       ws.middle2, ws.residual2);
    norm3.forward(ws.middle2, ws.normed3, ws.norm3);
    residual3_.forward(ws.middle2, ffn.forward(ws.normed3, ws.ffn), ws.output, ws.residual3);
    return ws.output;
  }

  // After forward(x, memory, …, ws). dy: (batch·Tq) × D  →  dx (skipped when null; may alias dy),
  // d_memory += dLoss/dmemory (skipped when null; sized and zeroed by the caller).
  void backward(const Rows<S, d_model>& x, const Rows<S, d_model>& memory, const Rows<S, d_model>& dy,
                Workspace& ws, Rows<S, d_model>* dx, Rows<S, d_model>* d_memory) {
    ffn.backward(ws.normed3, residual3_.backward(dy, ws.residual3), ws.ffn, &ws.d_normed);
    norm3.backward(ws.middle2, ws.d_normed, ws.norm3, &ws.d_normed);
    ws.d_middle2 = dy + ws.d_normed;
    multihead_attn.backward(ws.normed2, memory, residual2_.backward(ws.d_middle2, ws.residual2), ws.cross_attention,
                            &ws.d_normed, d_memory ? &ws.d_memory : nullptr);
    if (d_memory) {
      assert(d_memory->rows() == memory.rows());
      *d_memory += ws.d_memory;
    }
    norm2.backward(ws.middle1, ws.d_normed, ws.norm2, &ws.d_normed);
    ws.d_middle1 = ws.d_middle2 + ws.d_normed;
    self_attn.backward(ws.normed1, residual1_.backward(ws.d_middle1, ws.residual1), ws.self_attention, &ws.d_normed);
    norm1.backward(x, ws.d_normed, ws.norm1, dx ? &ws.d_normed : nullptr);
    if (dx) *dx = ws.d_middle1 + ws.d_normed;
  }

  Attention self_attn;
  Attention multihead_attn;
  Ffn ffn;
  Norm norm1;
  Norm norm2;
  Norm norm3;

 private:
  static std::string prefix(const std::string& name) { return name.empty() ? name : name + "."; }
  Residual residual1_;
  Residual residual2_;
  Residual residual3_;
};

}  // namespace gcrl::nn
