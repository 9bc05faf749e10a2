// Which keys a query may attend to. Four kinds, each optional, combined by OR (a key is
// hidden when any part hides it), with PyTorch's boolean convention: nonzero = hidden.
//
//   AttentionMask{}                                     every key visible
//   AttentionMask{.causal = true}                       query i sees keys j ≤ i (torch's
//                                                       triu(ones(Tq, Tk), 1), also for Tq ≠ Tk)
//   AttentionMask{.key_padding = padding}               batch × Tk bytes, per sequence: the
//                                                       key_padding_mask of nn.MultiheadAttention
//                                                       and the report's hindsight mask (§2.1 step 5)
//   AttentionMask{.key_lengths = lengths}               batch ints: keys j ≥ lengths[b] hidden
//   AttentionMask{.boolean = hidden}                    Tq × Tk bytes shared by the batch and
//                                                       the heads (torch's 2-D bool attn_mask)
//
// The mask only views its arrays: they must stay alive and unchanged until the backward.
// Causal and length masks are ranges, so the kernels skip hidden key tiles without reading
// anything; the byte masks are checked per element.
#pragma once

#include <algorithm>
#include <cassert>
#include <cstdint>
#include <span>

namespace gcrl::nn {

struct AttentionMask {
  bool causal = false;
  std::span<const std::uint8_t> key_padding{};  // batch × Tk, row-major
  std::span<const int> key_lengths{};           // batch
  std::span<const std::uint8_t> boolean{};      // Tq × Tk, row-major

  bool has_elementwise() const { return !key_padding.empty() || !boolean.empty(); }
  bool empty() const { return !causal && key_lengths.empty() && !has_elementwise(); }

  // Keys at or past this index are hidden from query i of sequence b.
  int key_end(int b, int i, int tk) const {
    int end = tk;
    if (causal) end = std::min(end, i + 1);
    if (!key_lengths.empty()) end = std::min(end, std::max(0, key_lengths[std::size_t(b)]));
    return end;
  }

  // The byte masks of (b, i), or null: key j is hidden when either row has a nonzero at j.
  const std::uint8_t* padding_row(int b, int tk) const {
    return key_padding.empty() ? nullptr : key_padding.data() + std::size_t(b) * std::size_t(tk);
  }
  const std::uint8_t* boolean_row(int i, int tk) const {
    return boolean.empty() ? nullptr : boolean.data() + std::size_t(i) * std::size_t(tk);
  }

  bool hidden(int b, int i, int j, int tk) const {
    if (j >= key_end(b, i, tk)) return true;
    const std::uint8_t* padding = padding_row(b, tk);
    const std::uint8_t* hide = boolean_row(i, tk);
    return (padding != nullptr && padding[j] != 0) || (hide != nullptr && hide[j] != 0);
  }

  // Sizes agree with a batch of `batch` sequences of tq queries and tk keys.
  bool fits(int batch, int tq, int tk) const {
    return (key_padding.empty() || key_padding.size() == std::size_t(batch) * std::size_t(tk)) &&
           (key_lengths.empty() || key_lengths.size() == std::size_t(batch)) &&
           (boolean.empty() || boolean.size() == std::size_t(tq) * std::size_t(tk));
  }
};

}  // namespace gcrl::nn
