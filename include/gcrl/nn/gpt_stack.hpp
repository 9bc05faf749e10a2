// A GPT's trunk: Config::layers GPT blocks (gpt_block.hpp) and the final LayerNorm, named as
// ../shared/anchors/torch_bench.py's models name them ("blocks.{i}.…", "ln_f.…"). Causal
// by default; forward(x, batch, mask, ws) takes any other mask (causal plus key padding).
#pragma once

#include "gcrl/nn/encoder_stack.hpp"
#include "gcrl/nn/gpt_block.hpp"

namespace gcrl::nn {

struct GptStackNames {
  using BlockNames = GptBlockNames;
  static constexpr const char* layers = "blocks";
  static constexpr const char* norm = "ln_f";
};

template <class S, BlockConfig Config>
class GptStack : public SelfAttentionStack<S, Config, GptStackNames> {
  using Base = SelfAttentionStack<S, Config, GptStackNames>;

 public:
  using Base::Base;
  using Base::forward;
  // x: (batch·T) × D  →  ws.output, every token attending to itself and its past.
  const Rows<S, Config::d_model>& forward(const Rows<S, Config::d_model>& x, int batch,
                                          typename Base::Workspace& ws) {
    return Base::forward(x, batch, AttentionMask{.causal = true}, ws);
  }
};

}  // namespace gcrl::nn
