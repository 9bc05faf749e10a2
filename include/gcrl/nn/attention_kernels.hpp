// Scaled dot-product attention kernels, forward and backward, for every sequence b and
// head h of a batch (the report's eq. 23, Vaswani et al. 2017):
//   O_bh = softmax(scale · Q_bh K_bhᵀ, hidden keys at −∞) V_bh,    scale = 1/√head_dim.
// Q_bh is rows b·tq … b·tq + tq − 1 of q and columns h·head_dim … (h+1)·head_dim − 1 (row
// stride ldq), so the projections of a multi-head layer are read where they lie; likewise
// K_bh, V_bh (tk rows), O_bh and the gradients. The products are attention_tiles.hpp's
// (Kᵀ and Vᵀ transposed once per item, everything else read in place).
//
// Two algorithms, which agree to rounding:
// - Direct: the whole probability matrix P_bh (tq × tk) is formed and kept, and the
//   backward reuses it (dV = Pᵀ dO, dP = dO Vᵀ, dS = P ⊙ (dP − rowsum(dO ⊙ O)), dQ = scale·dS K,
//   dK = scale·dSᵀ Q). Fastest for short sequences; memory batch·heads·tq·tk.
// - Flash (Dao et al. 2022, FlashAttention-2's loop order): queries in tiles of
//   flash_query_tile, keys in tiles of flash_key_tile, an online softmax (running max and
//   sum per row, the partial output rescaled as the max grows), and only the log-sum-exp
//   of each row kept; the backward recomputes each P tile from it. Memory is linear in T:
//   batch·heads·tq for the log-sum-exp, and per thread Kᵀ and Vᵀ of one item plus a few tiles.
// Auto takes Direct up to 200 × 200 weights per item (measured as fast or faster there,
// backward included) and Flash beyond.
// Masks cost no work where they hide: causal and length masks hide key ranges, whose tiles
// (and product columns) are skipped — Direct goes through causal rows in blocks, each
// computing only the keys its last row sees — and key padding (without a boolean mask) hides
// the same keys from every query of a sequence, so the visible keys are gathered into
// contiguous rows first (the backward scatters their gradients back). Only the boolean mask
// is applied element by element.
//
// Fully hidden rows: a query whose every key is hidden has all-zero attention weights, so
// its output row is zero and no gradient flows through it (PyTorch gives NaN there).
//
// Dropout on the attention weights (nn.MultiheadAttention's `dropout`): weight (b, h, i, j)
// is kept with probability 1 − p and scaled by 1/(1 − p). The keep/drop bit is a hash of
// (seed, b, h, i, j), so the flash path regenerates it without storing it; Direct hashes once,
// in the forward, and keeps the bits in the saved weights' signs (a dropped weight is saved
// negated), so its backward reads them back for free.
//
// Items (b, h) are split between the threads of nn::set_num_threads; each part has its own
// slice of the scratch buffer, so nothing is allocated here.
#pragma once

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <type_traits>

#include "gcrl/nn/attention_mask.hpp"
#include "gcrl/nn/attention_tiles.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/nn/thread_pool.hpp"

namespace gcrl::nn {

enum class AttentionAlgorithm { Auto, Direct, Flash };

namespace attention {

inline constexpr int flash_query_tile = 64;
inline constexpr int flash_key_tile = 128;
// Auto picks Direct while one item's probability matrix has at most this many entries.
inline constexpr long direct_max_entries = 200 * 200;
// Direct, causal: rows go in blocks of this many (a multiple of the 6- and 12-row product
// tiles), each computing only the keys its last row sees.
inline constexpr int direct_causal_block = 12;

// One batch of attention problems. tq, tk ≥ 1; the mask must fit (batch, tq, tk).
template <class S>
struct Problem {
  int batch = 1, heads = 1, head_dim = 1, tq = 1, tk = 1;
  const S* q = nullptr;
  int ldq = 0;
  const S* k = nullptr;
  int ldk = 0;
  const S* v = nullptr;
  int ldv = 0;
  AttentionMask mask{};
  double dropout = 0.0;  // probability of dropping an attention weight (0: off)
  std::uint64_t dropout_seed = 0;
  int query_tile = flash_query_tile;  // Flash tiles (tests shrink them to cover many tiles)
  int key_tile = flash_key_tile;

  S scale() const { return S(1) / std::sqrt(S(head_dim)); }
  int items() const { return batch * heads; }
  long entries() const { return long(tq) * long(tk); }
  // Where head h of sequence b starts in a matrix of row stride ld and `rows` rows per sequence.
  template <class P>
  P* at(P* base, int ld, int rows, int b, int h) const {
    return base + std::ptrdiff_t(b) * rows * ld + std::ptrdiff_t(h) * head_dim;
  }
};

template <class S>
AttentionAlgorithm resolve(AttentionAlgorithm algorithm, const Problem<S>& problem) {
  if (algorithm != AttentionAlgorithm::Auto) return algorithm;
  return problem.entries() <= direct_max_entries ? AttentionAlgorithm::Direct : AttentionAlgorithm::Flash;
}

namespace detail {

// The largest key_end over query rows [i0, i0 + rows): keys at or past it are hidden from all.
inline int tile_key_end(const AttentionMask& mask, int b, int i0, int rows, int tk) noexcept {
  if (!mask.causal && mask.key_lengths.empty()) return tk;
  int end = 0;
  for (int r = 0; r < rows; ++r) end = std::max(end, mask.key_end(b, i0 + r, tk));
  return end;
}

// Runs body(item, scratch_of_this_part) for every item, split between the pool's threads.
template <class S, class Body>
void for_each_item(int items, S* scratch, std::size_t scratch_per_part, Body&& body) {
  const int parts = std::max(1, std::min(num_threads(), items));
  auto run = [&](int part, int count) noexcept {
    S* own = scratch + std::size_t(part) * scratch_per_part;
    for (int item = items * part / count; item < items * (part + 1) / count; ++item) body(item, own);
  };
  if (parts > 1) {
    parallel_for(parts, run);
  } else {
    run(0, 1);
  }
}

}  // namespace detail

// ---- the keys of one item -----------------------------------------------------------------

namespace detail {

// Row stride of a transposed K or V (head_dim × keys): keys rounded up to whole vectors.
inline int transposed_stride(int tk) { return (tk + 15) / 16 * 16; }
template <class S>
std::size_t transposed_size(const Problem<S>& problem) {
  return pad<S>(std::size_t(problem.head_dim) * std::size_t(transposed_stride(problem.tk)));
}

// Key padding (without a boolean mask) hides the same keys from every query of a sequence,
// so the visible keys are gathered into contiguous rows first and the hidden ones cost
// nothing ("compaction"; the report's hindsight mask hides about half the keys).
inline bool compacts(const AttentionMask& mask) { return !mask.key_padding.empty() && mask.boolean.empty(); }
template <class S>
std::size_t compaction_size(const Problem<S>& problem) {
  if (!compacts(problem.mask)) return 0;
  return pad<S>(std::size_t(problem.tk)) + 2 * pad<S>(std::size_t(problem.tk) * std::size_t(problem.head_dim));
}

// The keys of one item as the kernels see them: the rows of K and V (in place, or the visible
// ones gathered), how many, and which of them each query sees.
template <class S>
struct ItemKeys {
  const S* k;
  int ldk;
  const S* v;
  int ldv;
  int count;             // keys in this key space: later ones are hidden from every query
  const S* index;        // compacted: the original position of key c (exact in S); else null
  const AttentionMask* mask;
  int b, tk;

  // Keys at or past end(i) are hidden from query i.
  int end(int i) const {
    if (index == nullptr) return mask->key_end(b, i, tk);
    if (!mask->causal) return count;
    return int(std::upper_bound(index, index + count, S(i)) - index);  // visible keys at positions ≤ i
  }
  // The largest end over query rows [i0, i0 + rows).
  int block_end(int i0, int rows) const {
    if (index == nullptr) return tile_key_end(*mask, b, i0, rows, tk);
    return end(i0 + rows - 1);  // ends grow with i
  }
  // Masks the scores of query i over keys [j0, j0 + cols) with −∞ and returns their max.
  S row_max(int i, int j0, int cols, S* row) const noexcept {
    const int visible = std::clamp(end(i) - j0, 0, cols);
    if (index != nullptr) return mask_row_max<S>(row, cols, visible, nullptr, nullptr);
    const std::uint8_t* padding = mask->padding_row(b, tk);
    const std::uint8_t* boolean = mask->boolean_row(i, tk);
    return mask_row_max(row, cols, visible, padding != nullptr ? padding + j0 : nullptr,
                        boolean != nullptr ? boolean + j0 : nullptr);
  }
#if defined(__AVX512F__)
  // Calls step(hidden_of), hidden_of(r) giving as bits which of keys [j0, j0 + cols), cols ≤ 64,
  // query i0 + r may not see (a constant function when the rows share one mask).
  template <class Step>
  void with_hidden(int i0, int j0, int cols, Step&& step) const noexcept {
    const std::uint8_t* padding = index != nullptr ? nullptr : mask->padding_row(b, tk);
    if (padding != nullptr) padding += j0;
    if (!mask->causal && mask->boolean.empty()) {
      const std::uint64_t shared = hidden_columns(std::clamp(end(i0) - j0, 0, cols), padding, nullptr);
      step([shared](int) noexcept { return shared; });
      return;
    }
    step([&](int r) noexcept {
      const std::uint8_t* boolean = index != nullptr ? nullptr : mask->boolean_row(i0 + r, tk);
      return hidden_columns(std::clamp(end(i0 + r) - j0, 0, cols), padding, boolean != nullptr ? boolean + j0 : nullptr);
    });
  }
#endif
  // row_max for query rows [i0, i0 + rows) of a block (row stride ld), into out[0, rows).
  void rows_max(int i0, int rows, int j0, int cols, S* p, Index ld, S* out) const noexcept {
#if defined(__AVX512F__)
    if constexpr (std::is_same_v<S, float>) {
      if (cols <= 64) {
        return with_hidden(i0, j0, cols, [&](auto&& hidden_of) { masked_rows_max(p, ld, rows, cols, hidden_of, out); });
      }
    }
#endif
    for (int r = 0; r < rows; ++r) out[r] = row_max(i0 + r, j0, cols, p + Index(r) * ld);
  }
  // The softmax over keys [0, cols) of query rows [i0, i0 + rows), in place (hidden keys and
  // fully hidden rows get zeros); row_max and row_sum: tq-sized scratch.
  void softmax(int i0, int rows, int cols, S* p, Index ld, S* row_max, S* row_sum) const noexcept {
#if defined(__AVX512F__)
    if constexpr (std::is_same_v<S, float>) {
      if (cols <= 16) {
        return with_hidden(i0, 0, cols, [&](auto&& hidden_of) { softmax_narrow_rows(p, ld, rows, cols, hidden_of); });
      }
    }
#endif
    rows_max(i0, rows, 0, cols, p, ld, row_max);
    exp_rows(p, ld, rows, cols, row_max, row_sum);  // a fully hidden row: zeros
    for (int r = 0; r < rows; ++r)
      if (row_sum[r] != S(0)) scale_row(p + Index(r) * ld, cols, S(1) / row_sum[r]);
  }
  // Original positions of keys j0 …, for the dropout bits (null: the identity).
  const S* columns(int j0) const { return index != nullptr ? index + j0 : nullptr; }
};

// The keys of sequence b; gathers the visible ones into `storage` (compaction_size values)
// when the mask compacts and hides any.
template <class S>
ItemKeys<S> item_keys(const Problem<S>& problem, int b, const S* k, const S* v, S* storage) {
  ItemKeys<S> keys{k, problem.ldk, v, problem.ldv, tile_key_end(problem.mask, b, 0, problem.tq, problem.tk),
                   nullptr, &problem.mask, b, problem.tk};
  if (!compacts(problem.mask)) return keys;
  const std::uint8_t* padding = problem.mask.padding_row(b, problem.tk);
  const int dh = problem.head_dim;
  S* index = storage;
  int visible = 0;
  for (int j = 0; j < keys.count; ++j)
    if (padding[j] == 0) index[visible++] = S(j);
  if (visible == keys.count) return keys;  // nothing hidden: read K and V in place
  S* k_rows = storage + pad<S>(std::size_t(problem.tk));
  S* v_rows = k_rows + pad<S>(std::size_t(problem.tk) * std::size_t(dh));
  for (int c = 0; c < visible; ++c) {
    const Index j = Index(index[c]);
    std::copy(k + j * problem.ldk, k + j * problem.ldk + dh, k_rows + Index(c) * dh);
    std::copy(v + j * problem.ldv, v + j * problem.ldv + dh, v_rows + Index(c) * dh);
  }
  return ItemKeys<S>{k_rows, dh, v_rows, dh, visible, index, &problem.mask, b, problem.tk};
}

}  // namespace detail

// ---- scratch sizes -----------------------------------------------------------------------

// Parts (threads) a call may split into; every size below is per part.
inline int parts_for(int items) { return std::max(1, std::min(num_threads(), items)); }

template <class S>
std::size_t forward_scratch(const Problem<S>& problem, AttentionAlgorithm algorithm) {
  const bool drop = problem.dropout > 0.0;
  const std::size_t common = detail::transposed_size(problem) + detail::compaction_size(problem);
  if (resolve(algorithm, problem) == AttentionAlgorithm::Direct)
    return common + 2 * detail::pad<S>(std::size_t(problem.tq)) +
           (drop ? detail::pad<S>(std::size_t(problem.entries())) : 0);
  const std::size_t tile = detail::pad<S>(std::size_t(problem.query_tile) * std::size_t(problem.key_tile));
  return common + tile * (drop ? 2 : 1) + 4 * detail::pad<S>(std::size_t(problem.query_tile));
}

template <class S>
std::size_t backward_scratch(const Problem<S>& problem, AttentionAlgorithm algorithm) {
  const bool drop = problem.dropout > 0.0;
  const std::size_t transposed = detail::transposed_size(problem);
  const std::size_t compaction = detail::compaction_size(problem);
  // delta, Vᵀ, the compacted keys and, when compacting, their dK and dV before the scatter
  const std::size_t common = detail::pad<S>(std::size_t(problem.tq)) + transposed + compaction +
                             (compaction > 0 ? 2 * detail::pad<S>(std::size_t(problem.tk) * std::size_t(problem.head_dim)) : 0);
  if (resolve(algorithm, problem) == AttentionAlgorithm::Direct)
    return common + detail::pad<S>(std::size_t(problem.entries())) * (drop ? 2 : 1);
  const std::size_t tile = detail::pad<S>(std::size_t(problem.query_tile) * std::size_t(problem.key_tile));
  return common + transposed + tile * (drop ? 3 : 2) + detail::pad<S>(std::size_t(problem.query_tile));
}

// What the forward keeps for the backward: the weights (Direct) or the log-sum-exp of every
// row (Flash).
template <class S>
std::size_t saved_size(const Problem<S>& problem, AttentionAlgorithm algorithm) {
  const std::size_t items = std::size_t(problem.items());
  if (resolve(algorithm, problem) == AttentionAlgorithm::Direct) return items * std::size_t(problem.entries());
  return items * std::size_t(problem.tq);
}

// ---- forward -----------------------------------------------------------------------------

// o: output (row stride ldo, same layout as q). saved: saved_size(...) values.
// scratch: parts_for(items) × forward_scratch(...) values.
template <class S>
void forward(const Problem<S>& problem, AttentionAlgorithm algorithm, S* o, int ldo, S* saved, S* scratch) {
  using detail::Index;
  assert(problem.mask.fits(problem.batch, problem.tq, problem.tk));
  assert(problem.tk < (1 << 24));  // compacted key positions are held exactly in S
  algorithm = resolve(algorithm, problem);
  const int tq = problem.tq, tk = problem.tk, dh = problem.head_dim, ldt = detail::transposed_stride(tk);
  const S scale = problem.scale();
  const detail::DropoutBits dropout(problem.dropout, problem.dropout_seed);
  const std::size_t per_part = forward_scratch(problem, algorithm);
  const bool direct = algorithm == AttentionAlgorithm::Direct;
  // Direct, causal: rows in blocks, each computing only the keys its last row sees.
  const int bq = direct ? (problem.mask.causal ? direct_causal_block : tq) : problem.query_tile;
  const int bk = direct ? tk : problem.key_tile;
  assert(bq >= 1 && bk >= 1);
  constexpr S minus_infinity = -std::numeric_limits<S>::infinity();

  detail::for_each_item(problem.items(), scratch, per_part, [&](int item, S* own) {
    const int b = item / problem.heads, h = item % problem.heads;
    const S* q = problem.at(problem.q, problem.ldq, tq, b, h);
    S* out = problem.at(o, ldo, tq, b, h);
    const auto keys = detail::item_keys(problem, b, problem.at(problem.k, problem.ldk, tk, b, h),
                                        problem.at(problem.v, problem.ldv, tk, b, h), own);
    S* kt = own + detail::compaction_size(problem);  // Kᵀ: head_dim × keys
    detail::transpose(keys.k, keys.count, dh, keys.ldk, kt, ldt);
    S* after_kt = kt + detail::transposed_size(problem);

    if (direct) {
      S* p = saved + std::size_t(item) * std::size_t(problem.entries());
      S* row_max = after_kt;
      S* row_sum = row_max + detail::pad<S>(std::size_t(tq));
      S* dropped = row_sum + detail::pad<S>(std::size_t(tq));
      for (int i0 = 0; i0 < tq; i0 += bq) {
        const int rows = std::min(bq, tq - i0);
        const int cols = keys.block_end(i0, rows);
        S* p_block = p + Index(i0) * tk;
        S* out_block = out + Index(i0) * ldo;
        if (cols == 0) {
          std::fill(p_block, p_block + Index(rows) * tk, S(0));
          for (int r = 0; r < rows; ++r) std::fill(out_block + Index(r) * ldo, out_block + Index(r) * ldo + dh, S(0));
          continue;
        }
        detail::product<S>(Trans::No, rows, cols, dh, scale, q + Index(i0) * problem.ldq, problem.ldq, kt, ldt, S(0),
                           p_block, tk);
        for (int r = 0; r < rows; ++r) std::fill(p_block + Index(r) * tk + cols, p_block + Index(r) * tk + tk, S(0));
        keys.softmax(i0, rows, cols, p_block, tk, row_max, row_sum);
        const S* weights = p_block;
        if (dropout.active) {
          dropout.apply_and_mark(p_block, tk, dropped, tk, rows, cols, item, i0, 0, tq, tk, keys.columns(0));
          weights = dropped;
        }
        detail::product<S>(Trans::No, rows, dh, cols, S(1), weights, tk, keys.v, keys.ldv, S(0), out_block, ldo);
      }
      return;
    }

    S* lse = saved + std::size_t(item) * std::size_t(tq);
    const std::size_t tile = detail::pad<S>(std::size_t(bq) * std::size_t(bk));
    S* s = after_kt;
    S* dropped = s + tile;
    S* running_max = dropped + (dropout.active ? tile : 0);
    S* running_sum = running_max + detail::pad<S>(std::size_t(bq));
    S* tile_max = running_sum + detail::pad<S>(std::size_t(bq));  // the running max after this tile
    S* tile_sum = tile_max + detail::pad<S>(std::size_t(bq));
    for (int i0 = 0; i0 < tq; i0 += bq) {
      const int rows = std::min(bq, tq - i0);
      S* out_tile = out + Index(i0) * ldo;
      for (int r = 0; r < rows; ++r) {
        running_max[r] = minus_infinity;
        running_sum[r] = S(0);
        std::fill(out_tile + Index(r) * ldo, out_tile + Index(r) * ldo + dh, S(0));
      }
      const int visible = keys.block_end(i0, rows);
      for (int j0 = 0; j0 < visible; j0 += bk) {
        const int cols = std::min(bk, visible - j0);
        detail::product<S>(Trans::No, rows, cols, dh, scale, q + Index(i0) * problem.ldq, problem.ldq, kt + j0, ldt,
                           S(0), s, bk);
        keys.rows_max(i0, rows, j0, cols, s, bk, tile_max);
        for (int r = 0; r < rows; ++r) tile_max[r] = std::max(running_max[r], tile_max[r]);
        detail::exp_rows(s, bk, rows, cols, tile_max, tile_sum);  // nothing visible yet: zeros
        for (int r = 0; r < rows; ++r) {
          const S new_max = tile_max[r];
          if (running_max[r] != new_max) {
            const S correction = running_max[r] == minus_infinity ? S(0) : std::exp(running_max[r] - new_max);
            running_sum[r] *= correction;
            if (correction != S(0)) detail::scale_row(out_tile + Index(r) * ldo, dh, correction);
            running_max[r] = new_max;
          }
          running_sum[r] += tile_sum[r];
        }
        const S* weights = s;
        if (dropout.active) {
          dropout.apply(s, bk, dropped, bk, rows, cols, item, i0, j0, tq, tk, keys.columns(j0));
          weights = dropped;
        }
        detail::product<S>(Trans::No, rows, dh, cols, S(1), weights, bk, keys.v + Index(j0) * keys.ldv, keys.ldv,
                           S(1), out_tile, ldo);
      }
      for (int r = 0; r < rows; ++r) {
        if (running_sum[r] == S(0)) {  // fully hidden: the output row stays zero
          lse[i0 + r] = minus_infinity;
          continue;
        }
        detail::scale_row(out_tile + Index(r) * ldo, dh, S(1) / running_sum[r]);
        lse[i0 + r] = running_max[r] + std::log(running_sum[r]);
      }
    }
  });
}

// ---- backward ----------------------------------------------------------------------------

// Given the forward's output o and saved values, and dout = dLoss/dO: writes dq, dk, dv
// (same layouts as q, k, v; overwritten). scratch: parts_for(items) × backward_scratch(...).
template <class S>
void backward(const Problem<S>& problem, AttentionAlgorithm algorithm, const S* o, int ldo, const S* saved,
              const S* dout, int lddo, S* dq, int lddq, S* dk, int lddk, S* dv, int lddv, S* scratch) {
  using detail::Index;
  algorithm = resolve(algorithm, problem);
  const int tq = problem.tq, tk = problem.tk, dh = problem.head_dim, ldt = detail::transposed_stride(tk);
  const S scale = problem.scale();
  const detail::DropoutBits dropout(problem.dropout, problem.dropout_seed);
  const std::size_t per_part = backward_scratch(problem, algorithm);
  const bool direct = algorithm == AttentionAlgorithm::Direct;
  auto zero_rows = [dh](S* at, int ld, int from, int to) {
    for (int r = from; r < to; ++r) std::fill(at + Index(r) * ld, at + Index(r) * ld + dh, S(0));
  };

  detail::for_each_item(problem.items(), scratch, per_part, [&](int item, S* own) {
    const int b = item / problem.heads, h = item % problem.heads;
    const S* q = problem.at(problem.q, problem.ldq, tq, b, h);
    const S* out = problem.at(o, ldo, tq, b, h);
    const S* d_out = problem.at(dout, lddo, tq, b, h);
    S* d_q = problem.at(dq, lddq, tq, b, h);
    S* d_k_out = problem.at(dk, lddk, tk, b, h);
    S* d_v_out = problem.at(dv, lddv, tk, b, h);
    const auto keys = detail::item_keys(problem, b, problem.at(problem.k, problem.ldk, tk, b, h),
                                        problem.at(problem.v, problem.ldv, tk, b, h), own);
    const bool compacted = keys.index != nullptr;
    S* next = own + detail::compaction_size(problem);
    // dK and dV of the keys in this key space: in place, or (compacted) gathered, then scattered.
    S* d_k = d_k_out;
    S* d_v = d_v_out;
    int ld_dk = lddk, ld_dv = lddv;
    if (compacted) {
      d_k = next;
      d_v = d_k + detail::pad<S>(std::size_t(tk) * std::size_t(dh));
      ld_dk = ld_dv = dh;
      zero_rows(d_k_out, lddk, 0, tk);
      zero_rows(d_v_out, lddv, 0, tk);
    } else {
      zero_rows(d_k_out, lddk, keys.count, tk);  // keys hidden from every query get no gradient
      zero_rows(d_v_out, lddv, keys.count, tk);
    }
    if (detail::compaction_size(problem) > 0) next += 2 * detail::pad<S>(std::size_t(tk) * std::size_t(dh));
    if (keys.count == 0) {
      zero_rows(d_q, lddq, 0, tq);
      return;
    }
    auto scatter = [&] {
      if (!compacted) return;
      for (int c = 0; c < keys.count; ++c) {
        const Index j = Index(keys.index[c]);
        std::copy(d_k + Index(c) * dh, d_k + Index(c) * dh + dh, d_k_out + j * lddk);
        std::copy(d_v + Index(c) * dh, d_v + Index(c) * dh + dh, d_v_out + j * lddv);
      }
    };
    // delta_i = rowsum(dP ⊙ P) = dO_i · O_i (with or without dropout).
    S* delta = next;
    for (int i = 0; i < tq; ++i) delta[i] = detail::dot(d_out + Index(i) * lddo, out + Index(i) * ldo, dh);
    S* vt = delta + detail::pad<S>(std::size_t(tq));  // Vᵀ: head_dim × keys
    detail::transpose(keys.v, keys.count, dh, keys.ldv, vt, ldt);
    S* after_vt = vt + detail::transposed_size(problem);
    const int all = keys.count;

    if (direct) {
      const S* p = saved + std::size_t(item) * std::size_t(problem.entries());
      S* ds = after_vt;
      S* dropped = ds + detail::pad<S>(std::size_t(problem.entries()));
      const S* weights = p;
      if (dropout.active) {
        dropout.kept_weights(p, tk, dropped, tk, tq, all);
        weights = dropped;
      }
      detail::product<S>(Trans::Yes, all, dh, tq, S(1), weights, tk, d_out, lddo, S(0), d_v, ld_dv);  // dV = PᵀdO
      const int block = problem.mask.causal ? direct_causal_block : tq;
      for (int i0 = 0; i0 < tq; i0 += block) {
        const int rows = std::min(block, tq - i0);
        const int cols = keys.block_end(i0, rows);
        S* ds_block = ds + Index(i0) * tk;
        for (int r = 0; r < rows; ++r) std::fill(ds_block + Index(r) * tk + cols, ds_block + Index(r) * tk + all, S(0));
        if (cols == 0) {
          zero_rows(d_q, lddq, i0, i0 + rows);
          continue;
        }
        detail::product<S>(Trans::No, rows, cols, dh, S(1), d_out + Index(i0) * lddo, lddo, vt, ldt, S(0), ds_block,
                           tk);  // dP = dO Vᵀ
        for (int r = 0; r < rows; ++r) {
          S* row = ds_block + Index(r) * tk;
          const S* prob = p + Index(i0 + r) * tk;
          const S d = delta[i0 + r];
          if (dropout.active) {
            dropout.dropped_gradient(prob, row, cols, d);
          } else {
            for (int j = 0; j < cols; ++j) row[j] = prob[j] * (row[j] - d);
          }
        }
        detail::product<S>(Trans::No, rows, dh, cols, scale, ds_block, tk, keys.k, keys.ldk, S(0),
                           d_q + Index(i0) * lddq, lddq);  // dQ = scale·dS K
      }
      detail::product<S>(Trans::Yes, all, dh, tq, scale, ds, tk, q, problem.ldq, S(0), d_k, ld_dk);  // dK = scale·dSᵀQ
      scatter();
      return;
    }

    const int bq = problem.query_tile, bk = problem.key_tile;
    const S* lse = saved + std::size_t(item) * std::size_t(tq);
    const std::size_t tile = detail::pad<S>(std::size_t(bq) * std::size_t(bk));
    S* kt = after_vt;  // Kᵀ, to recompute the scores
    detail::transpose(keys.k, all, dh, keys.ldk, kt, ldt);
    S* p = kt + detail::transposed_size(problem);
    S* ds = p + tile;
    S* dropped = ds + tile;
    S* unused_sums = dropped + (dropout.active ? tile : 0);
    zero_rows(d_q, lddq, 0, tq);
    zero_rows(d_k, ld_dk, 0, all);
    zero_rows(d_v, ld_dv, 0, all);
    for (int j0 = 0; j0 < all; j0 += bk) {
      const int cols = std::min(bk, all - j0);
      for (int i0 = 0; i0 < tq; i0 += bq) {
        const int rows = std::min(bq, tq - i0);
        if (keys.block_end(i0, rows) <= j0) continue;  // the whole tile is hidden
        const S* q_tile = q + Index(i0) * problem.ldq;
        detail::product<S>(Trans::No, rows, cols, dh, scale, q_tile, problem.ldq, kt + j0, ldt, S(0), p, bk);
        keys.rows_max(i0, rows, j0, cols, p, bk, unused_sums);  // (only the masking is needed)
        detail::exp_rows(p, bk, rows, cols, lse + i0, unused_sums);  // P = e^(S − lse); hidden rows: zeros
        const S* weights = p;
        if (dropout.active) {
          dropout.apply(p, bk, dropped, bk, rows, cols, item, i0, j0, tq, tk, keys.columns(j0));
          weights = dropped;
        }
        const S* d_out_tile = d_out + Index(i0) * lddo;
        detail::product<S>(Trans::Yes, cols, dh, rows, S(1), weights, bk, d_out_tile, lddo, S(1),
                           d_v + Index(j0) * ld_dv, ld_dv);
        detail::product<S>(Trans::No, rows, cols, dh, S(1), d_out_tile, lddo, vt + j0, ldt, S(0), ds, bk);
        if (dropout.active) dropout.apply(ds, bk, ds, bk, rows, cols, item, i0, j0, tq, tk, keys.columns(j0));
        for (int r = 0; r < rows; ++r) {
          S* row = ds + Index(r) * bk;
          const S* prob = p + Index(r) * bk;
          const S d = delta[i0 + r];
          for (int c = 0; c < cols; ++c) row[c] = prob[c] * (row[c] - d);
        }
        detail::product<S>(Trans::No, rows, dh, cols, scale, ds, bk, keys.k + Index(j0) * keys.ldk, keys.ldk, S(1),
                           d_q + Index(i0) * lddq, lddq);
        detail::product<S>(Trans::Yes, cols, dh, rows, scale, ds, bk, q_tile, problem.ldq, S(1),
                           d_k + Index(j0) * ld_dk, ld_dk);
      }
    }
    scatter();
  });
}

}  // namespace attention
}  // namespace gcrl::nn
