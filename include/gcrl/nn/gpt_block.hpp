// A GPT-2 block (Radford et al. 2019): the pre-LayerNorm self-attention block of
// encoder_block.hpp under a GPT's tensor names, as ../shared/anchors/torch_bench.py's Block
// names them — ln1, attn.qkv (W_q; W_k; W_v stacked), attn.proj, ln2, mlp.0, mlp.2 — and with
// GPT-2's tanh-approximate GELU by default (GptConfig). Used with a causal mask:
//   block.forward(x, batch, AttentionMask{.causal = true}, ws)
// Dropout (zero in torch_bench's Block) sits on the attention weights and after attn.proj and
// mlp.2, as in nanoGPT; none in the MLP's hidden layer.
#pragma once

#include "gcrl/nn/encoder_block.hpp"

namespace gcrl::nn {

struct GptBlockNames {
  static constexpr const char* attention = "attn";
  static constexpr AttentionNames attention_tensors = AttentionNames::gpt();
  static constexpr const char* norm1 = "ln1";
  static constexpr const char* norm2 = "ln2";
  static constexpr const char* linear1 = "mlp.0";
  static constexpr const char* linear2 = "mlp.2";
  static constexpr bool hidden_dropout = false;
};

// d_model, heads, L blocks, a 4·d_model MLP with GELU (tanh), dropout p.
template <int DModel, int Heads, int Layers = 1, double Dropout = 0.0>
using GptConfig = TransformerConfig<DModel, Heads, 4 * DModel, GELUTanh, Layers, Dropout>;

template <class S, BlockConfig Config>
using GptBlock = PreNormSelfAttentionBlock<S, Config, GptBlockNames>;

}  // namespace gcrl::nn
