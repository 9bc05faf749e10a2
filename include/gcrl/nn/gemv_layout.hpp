// The weight layout of the batch-1 acting kernels (bf16_inference.hpp, int8_inference.hpp).
// Outputs come in blocks of 16 (one 512-bit vector of fp32 or int32 sums), inputs in runs of K
// (what one dot-product instruction sums per lane: 2 bf16 or 4 int8). Blocks are computed in
// groups of 8, then 4, 2 and 1 for the rest, each group holding 16 accumulators, so no
// horizontal sums are needed. A group of `size` blocks from block b0 keeps, for each input run
// q, `size` vectors of [16 outputs × K inputs], in the order the kernel reads them.
#pragma once

#include <cstddef>

namespace gcrl::nn {

template <int K>
struct GemvLayout {
  static constexpr int inputs_per_lane = K;
  static constexpr int vector_elements = 16 * K;

  static constexpr int pad(int n, int to) { return (n + to - 1) / to * to; }
  static constexpr int blocks(int outputs) { return pad(outputs, 16) / 16; }
  static constexpr int runs(int inputs) { return pad(inputs, K) / K; }
  static constexpr int group_size(int blocks_left) {
    return blocks_left >= 8 ? 8 : blocks_left >= 4 ? 4 : blocks_left >= 2 ? 2 : 1;
  }
  // Where W(j, p) lives, for a layer of `total_blocks` output blocks and `run_count` input runs.
  static constexpr std::size_t at(int total_blocks, int run_count, int j, int p) {
    int b0 = 0;
    while (b0 + group_size(total_blocks - b0) <= j / 16) b0 += group_size(total_blocks - b0);
    const int size = group_size(total_blocks - b0);
    return std::size_t(b0) * run_count * vector_elements +
           (std::size_t(p / K) * size + (j / 16 - b0)) * vector_elements + (j % 16) * K + p % K;
  }
  static constexpr std::size_t elements(int outputs, int inputs) {
    return std::size_t(blocks(outputs)) * runs(inputs) * vector_elements;
  }
};

}  // namespace gcrl::nn
