// A stack of Config::layers pre-LN self-attention blocks and a final LayerNorm:
// TransformerEncoder<S, Config> is torch.nn.TransformerEncoder(TransformerEncoderLayer(…,
// batch_first=True, norm_first=True), num_layers, norm=LayerNorm(d_model)), tensors
// "<name>.layers.{i}.…" and "<name>.norm.…". gpt_stack.hpp gives a GPT's ("blocks.{i}", "ln_f").
//
//   TransformerEncoder<float, TransformerConfig<8, 1, 32, ReLU, 2, 0.1>> encoder(arena, "encoder", rng);
//   const auto& y = encoder.forward(x, batch, AttentionMask{.key_padding = pad}, ws);
//   encoder.backward(x, dy, ws, &dx);   // dx may alias dy; parameter gradients accumulate
// Every block's activations stay in the workspace for the backward; nothing is allocated once
// a batch shape has been seen.
#pragma once

#include <array>
#include <string>
#include <utility>

#include "gcrl/nn/encoder_block.hpp"
#include "gcrl/nn/gpt_block.hpp"

namespace gcrl::nn {

struct EncoderStackNames {
  using BlockNames = EncoderLayerNames;
  static constexpr const char* layers = "layers";
  static constexpr const char* norm = "norm";
};

template <class S, BlockConfig Config, class Names = EncoderStackNames>
class SelfAttentionStack {
 public:
  static constexpr int d_model = Config::d_model;
  static constexpr int layers = Config::layers;
  using Block = PreNormSelfAttentionBlock<S, Config, typename Names::BlockNames>;
  using Norm = LayerNorm<S, d_model>;
  static constexpr std::size_t arena_size = std::size_t(layers) * Block::arena_size + Norm::arena_size;

  struct Workspace {
    std::array<typename Block::Workspace, layers> blocks;
    typename Norm::Workspace norm;
    Rows<S, d_model> output;
    Rows<S, d_model> d_stream;  // backward: the gradient flowing down the blocks
  };

  SelfAttentionStack(ParameterArena<S>& arena, const std::string& name, Rng& rng)
      : blocks(make_blocks(arena, prefix(name) + Names::layers + ".", rng, std::make_index_sequence<layers>{})),
        norm(arena, prefix(name) + Names::norm) {}

  void init_default(Rng& rng) {
    for (auto& block : blocks) block.init_default(rng);
    norm.init_default();
  }
  void set_training(bool training) {
    for (auto& block : blocks) block.set_training(training);
  }
  template <class F>
  void for_each_rng(F&& f) {
    for (auto& block : blocks) block.for_each_rng(f);
  }

  // x: (batch·T) × D  →  ws.output: (batch·T) × D
  const Rows<S, d_model>& forward(const Rows<S, d_model>& x, int batch, const AttentionMask& mask, Workspace& ws) {
    const Rows<S, d_model>* input = &x;
    for (int i = 0; i < layers; ++i) input = &blocks[i].forward(*input, batch, mask, ws.blocks[i]);
    norm.forward(*input, ws.output, ws.norm);
    return ws.output;
  }

  // After forward(x, …, ws). dy: (batch·T) × D  →  dx (skipped when null; may alias dy).
  void backward(const Rows<S, d_model>& x, const Rows<S, d_model>& dy, Workspace& ws, Rows<S, d_model>* dx) {
    norm.backward(block_input(x, ws, layers), dy, ws.norm, layers > 0 || dx ? &ws.d_stream : nullptr);
    for (int i = layers - 1; i >= 0; --i)
      blocks[i].backward(block_input(x, ws, i), ws.d_stream, ws.blocks[i], i > 0 ? &ws.d_stream : dx);
    if (layers == 0 && dx) *dx = ws.d_stream;
  }

  std::array<Block, layers> blocks;
  Norm norm;

 private:
  static std::string prefix(const std::string& name) { return name.empty() ? name : name + "."; }
  // The input of block i (i == layers: of the final norm).
  static const Rows<S, d_model>& block_input(const Rows<S, d_model>& x, const Workspace& ws, int i) {
    return i == 0 ? x : ws.blocks[i - 1].output;
  }
  template <std::size_t... I>
  static std::array<Block, layers> make_blocks(ParameterArena<S>& arena, const std::string& prefix, Rng& rng,
                                               std::index_sequence<I...>) {
    return {Block(arena, prefix + std::to_string(I), rng)...};  // a braced list: in order
  }
};

template <class S, BlockConfig Config>
using TransformerEncoder = SelfAttentionStack<S, Config, EncoderStackNames>;

}  // namespace gcrl::nn
