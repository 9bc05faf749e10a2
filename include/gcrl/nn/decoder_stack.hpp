// A stack of Config::layers pre-LN decoder blocks (decoder_block.hpp) and a final LayerNorm:
// TransformerDecoder<S, Config> is torch.nn.TransformerDecoder(TransformerDecoderLayer(…,
// batch_first=True, norm_first=True), num_layers, norm=LayerNorm(d_model)), tensors
// "<name>.layers.{i}.…" and "<name>.norm.…". Every block attends to the same memory.
//
//   const auto& y = decoder.forward(tgt, memory, batch, tgt_mask, memory_mask, ws);
//   decoder.backward(tgt, memory, dy, ws, &dtgt, &dmemory);  // both overwritten; dtgt may alias dy
#pragma once

#include <array>
#include <string>
#include <utility>

#include "gcrl/nn/decoder_block.hpp"

namespace gcrl::nn {

template <class S, BlockConfig Config>
class TransformerDecoder {
 public:
  static constexpr int d_model = Config::d_model;
  static constexpr int layers = Config::layers;
  using Block = TransformerDecoderBlock<S, Config>;
  using Norm = LayerNorm<S, d_model>;
  static constexpr std::size_t arena_size = std::size_t(layers) * Block::arena_size + Norm::arena_size;

  struct Workspace {
    std::array<typename Block::Workspace, layers> blocks;
    typename Norm::Workspace norm;
    Rows<S, d_model> output;
    Rows<S, d_model> d_stream;
  };

  TransformerDecoder(ParameterArena<S>& arena, const std::string& name, Rng& rng)
      : blocks(make_blocks(arena, prefix(name) + "layers.", rng, std::make_index_sequence<layers>{})),
        norm(arena, prefix(name) + "norm") {}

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

  // tgt: (batch·Tq) × D, memory: (batch·Tk) × D  →  ws.output: (batch·Tq) × D
  const Rows<S, d_model>& forward(const Rows<S, d_model>& tgt, const Rows<S, d_model>& memory, int batch,
                                  const AttentionMask& tgt_mask, const AttentionMask& memory_mask, Workspace& ws) {
    const Rows<S, d_model>* input = &tgt;
    for (int i = 0; i < layers; ++i)
      input = &blocks[i].forward(*input, memory, batch, tgt_mask, memory_mask, ws.blocks[i]);
    norm.forward(*input, ws.output, ws.norm);
    return ws.output;
  }

  // After forward(tgt, memory, …, ws). dy: (batch·Tq) × D  →  dtgt (may alias dy), dmemory
  // (overwritten); each skipped when null. Accumulates every parameter gradient.
  void backward(const Rows<S, d_model>& tgt, const Rows<S, d_model>& memory, const Rows<S, d_model>& dy,
                Workspace& ws, Rows<S, d_model>* dtgt, Rows<S, d_model>* dmemory) {
    if (dmemory) dmemory->setZero(memory.rows(), d_model);
    norm.backward(block_input(tgt, ws, layers), dy, ws.norm, layers > 0 || dtgt ? &ws.d_stream : nullptr);
    for (int i = layers - 1; i >= 0; --i)
      blocks[i].backward(block_input(tgt, ws, i), memory, ws.d_stream, ws.blocks[i], i > 0 ? &ws.d_stream : dtgt,
                         dmemory);
    if (layers == 0 && dtgt) *dtgt = ws.d_stream;
  }

  std::array<Block, layers> blocks;
  Norm norm;

 private:
  static std::string prefix(const std::string& name) { return name.empty() ? name : name + "."; }
  static const Rows<S, d_model>& block_input(const Rows<S, d_model>& tgt, const Workspace& ws, int i) {
    return i == 0 ? tgt : ws.blocks[i - 1].output;
  }
  template <std::size_t... I>
  static std::array<Block, layers> make_blocks(ParameterArena<S>& arena, const std::string& prefix, Rng& rng,
                                               std::index_sequence<I...>) {
    return {Block(arena, prefix + std::to_string(I), rng)...};
  }
};

}  // namespace gcrl::nn
