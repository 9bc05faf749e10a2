// The tile-level pieces of the attention kernels (attention_kernels.hpp): the small matrix
// products of one (sequence, head) item, a transpose, the masked row max and exp of the
// softmax, and the counter-based dropout bits.
//
// Why its own products rather than nn::gemm: an item's products are small (60 × 60 × 32 for
// the report's shapes) and each operand is used by several of them, so gemm's per-call
// packing of B (a transpose, for QKᵀ) costs as much as the arithmetic. Here Kᵀ (and Vᵀ for
// the backward) is transposed once per item, every other operand is read in place — a
// transposed A through its strides, B row-major with masked loads at the edge — and a
// register-blocked FMA micro-kernel (R rows × up to 4 vectors of 16 columns) computes each
// tile of C. Double, and builds without AVX-512, use nn::gemm.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#include <utility>

#include <Eigen/Core>

#include "gcrl/nn/gemm.hpp"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace gcrl::nn::attention::detail {

using Index = std::ptrdiff_t;

// Scratch regions start on cache lines (64 bytes), so threads never share one.
template <class S>
constexpr std::size_t pad(std::size_t n) {
  constexpr std::size_t line = 64 / sizeof(S);
  return (n + line - 1) / line * line;
}

#if defined(__AVX512F__)
using gcrl::nn::detail::avx512::high_half, gcrl::nn::detail::avx512::low_half, gcrl::nn::detail::avx512::max16,
    gcrl::nn::detail::avx512::sum16;
#endif

// ---- products ----------------------------------------------------------------------------

#if defined(__AVX512F__)
namespace avx512 {

using gcrl::nn::detail::avx512::lane_mask;

// C[R × (NV·16)] = alpha · A·B + beta·C (beta == 0: C is not read) over k steps, where
// A(r, p) = a[r·rs + p·cs] (row-major A: rs = lda, cs = 1; Aᵀ of a row-major matrix: rs = 1,
// cs = lda) and B is row-major (row stride ldb). The last of the NV column vectors is
// loaded and stored under `last`.
template <int R, int NV>
void tile(int k, const float* a, Index rs, Index cs, const float* b, Index ldb, __mmask16 last, float alpha,
          float beta, float* c, Index ldc) noexcept {
  __m512 acc[R][NV];
#pragma GCC unroll 16
  for (int r = 0; r < R; ++r) {
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_setzero_ps();
  }
  for (int p = 0; p < k; ++p) {
    __m512 bv[NV];
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v)
      bv[v] = v == NV - 1 ? _mm512_maskz_loadu_ps(last, b + v * 16) : _mm512_loadu_ps(b + v * 16);
    const float* column = a + p * cs;
#pragma GCC unroll 16
    for (int r = 0; r < R; ++r) {
      const __m512 av = _mm512_set1_ps(column[r * rs]);
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_fmadd_ps(av, bv[v], acc[r][v]);
    }
    b += ldb;
  }
  const __m512 alpha_v = _mm512_set1_ps(alpha), beta_v = _mm512_set1_ps(beta);
#pragma GCC unroll 16
  for (int r = 0; r < R; ++r) {
    float* row = c + r * ldc;
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) {
      const __mmask16 mask = v == NV - 1 ? last : __mmask16(0xFFFF);
      __m512 result = _mm512_mul_ps(acc[r][v], alpha_v);
      if (beta != 0.0f) result = _mm512_fmadd_ps(beta_v, _mm512_maskz_loadu_ps(mask, row + v * 16), result);
      _mm512_mask_storeu_ps(row + v * 16, mask, result);
    }
  }
}

using Tile = void (*)(int, const float*, Index, Index, const float*, Index, __mmask16, float, float, float*, Index);

// Rows per tile for NV vectors: 24 accumulators at 3–4 vectors, 12 below (enough
// independent FMAs to cover the latency, registers left for B and the broadcast).
constexpr int max_rows(int nv) { return nv >= 4 ? 6 : nv == 3 ? 8 : 12; }

template <int NV, std::size_t... I>
constexpr std::array<Tile, sizeof...(I)> make_tiles(std::index_sequence<I...>) noexcept {
  return {&tile<int(I) + 1, NV>...};
}
template <int NV>
inline constexpr auto tiles = make_tiles<NV>(std::make_index_sequence<max_rows(NV)>{});

// x[index[l]] in lane l (the maskz form, for GCC 12's false warning: see gemm.hpp's low_half).
inline __m512 permute(__m512i index, __m512 x) noexcept {
  return _mm512_maskz_permutexvar_ps(__mmask16(0xFFFF), index, x);
}

// C[R × n] = alpha · A·B + beta·C (beta == 0: C is not read) for n ≤ 8, as in O = P·V and
// dQ = dS·K at head dim 8, where tile<R, 1> would leave half of every vector at zero. Here lane
// 2j accumulates the even k steps of column j and lane 2j + 1 the odd ones: B's rows p and
// p + 1 are interleaved once per pair, and A's entries (r, p), (r, p + 1), side by side in a
// row-major A (row stride lda), are broadcast as one 64-bit value, so each FMA does two steps.
// The lane pairs are summed at the end. One or two rows keep two sets of sums, so their chains
// of dependent FMAs are half as long.
template <int R>
void pair_tile(int k, const float* a, Index lda, const float* b, Index ldb, int n, float alpha, float beta,
               float* c, Index ldc) noexcept {
  constexpr int sets = R <= 2 ? 2 : 1;
  const __mmask8 columns = __mmask8(lane_mask(n));
  const __m512i interleave = _mm512_setr_epi32(0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15);
  __m512 acc[sets][R];
#pragma GCC unroll 16
  for (int r = 0; r < R; ++r)
    for (int s = 0; s < sets; ++s) acc[s][r] = _mm512_setzero_ps();
  auto step_pair = [&](int set, int p) {
    const __m256 even = _mm256_maskz_loadu_ps(columns, b + Index(p) * ldb);
    const __m256 odd = _mm256_maskz_loadu_ps(columns, b + Index(p + 1) * ldb);
    const __m512 bp = permute(interleave, _mm512_insertf32x8(_mm512_castps256_ps512(even), odd, 1));
#pragma GCC unroll 16
    for (int r = 0; r < R; ++r) {
      double two;
      std::memcpy(&two, a + r * lda + p, sizeof two);
      acc[set][r] = _mm512_fmadd_ps(_mm512_castpd_ps(_mm512_set1_pd(two)), bp, acc[set][r]);
    }
  };
  int p = 0;
  if constexpr (sets == 2)
    for (; p + 4 <= k; p += 4) {
      step_pair(0, p);
      step_pair(1, p + 2);
    }
  for (; p + 2 <= k; p += 2) step_pair(0, p);
  if (p < k) {  // the last, odd step: B's row in the even lanes, zeros in the odd ones
    const __m512 bp = permute(interleave, _mm512_zextps256_ps512(_mm256_maskz_loadu_ps(columns, b + Index(p) * ldb)));
#pragma GCC unroll 16
    for (int r = 0; r < R; ++r) acc[0][r] = _mm512_fmadd_ps(_mm512_set1_ps(a[r * lda + p]), bp, acc[0][r]);
  }
  const __m512i evens = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 0, 2, 4, 6, 8, 10, 12, 14);
  const __m256 alpha_v = _mm256_set1_ps(alpha), beta_v = _mm256_set1_ps(beta);
#pragma GCC unroll 16
  for (int r = 0; r < R; ++r) {
    __m512 sum = acc[0][r];
    if constexpr (sets == 2) sum = _mm512_add_ps(sum, acc[1][r]);
    sum = _mm512_add_ps(sum, _mm512_maskz_permute_ps(0xFFFF, sum, 0b10110001));  // lanes 2j and 2j + 1: column j
    __m256 result = _mm256_mul_ps(low_half(permute(evens, sum)), alpha_v);
    float* row = c + r * ldc;
    if (beta != 0.0f) result = _mm256_fmadd_ps(beta_v, _mm256_maskz_loadu_ps(columns, row), result);
    _mm256_mask_storeu_ps(row, columns, result);
  }
}

using PairTile = void (*)(int, const float*, Index, const float*, Index, int, float, float, float*, Index);

// {tile_of(1), …, tile_of(N)}: a table of one tile template's row counts 1…N.
template <class Tile, std::size_t... I, class TileOf>
constexpr std::array<Tile, sizeof...(I)> tile_table(TileOf tile_of, std::index_sequence<I...>) noexcept {
  return {tile_of(std::integral_constant<int, int(I) + 1>{})...};
}

inline constexpr int pair_rows = 12;
inline constexpr auto pair_tiles =
    tile_table<PairTile>([](auto rows) { return &pair_tile<rows()>; }, std::make_index_sequence<pair_rows>{});

// C[Rows × n] = alpha · A·B + beta·C for n ≤ 8 and Aᵀ of a row-major matrix (A(r, p) =
// a[r + p·cs]), as in dV = Pᵀ·dO and dK = dSᵀ·Q at head dim 8. Here the entries side by side
// are two rows at one k: lane 2j of sum i holds row 2i's column j and lane 2j + 1 row 2i + 1's,
// one 64-bit broadcast of the two entries times B's row p with each entry doubled. With an odd
// Rows the last sum's second row is zero (its entry is not read: it may lie past the matrix).
template <int Rows>
void row_pair_tile(int k, const float* a, Index cs, const float* b, Index ldb, int n, float alpha, float beta,
                   float* c, Index ldc) noexcept {
  constexpr int P = (Rows + 1) / 2;
  constexpr bool odd = Rows % 2 == 1;
  const __mmask8 columns = __mmask8(lane_mask(n));
  const __m512i doubled = _mm512_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7);
  __m512 acc[P];
#pragma GCC unroll 12
  for (int i = 0; i < P; ++i) acc[i] = _mm512_setzero_ps();
  for (int p = 0; p < k; ++p) {
    const __m512 bd = permute(doubled, _mm512_zextps256_ps512(_mm256_maskz_loadu_ps(columns, b + Index(p) * ldb)));
    const float* column = a + Index(p) * cs;
#pragma GCC unroll 12
    for (int i = 0; i < P; ++i) {
      __m512 two;
      if (odd && i == P - 1) {
        std::uint32_t one;
        std::memcpy(&one, column + 2 * i, sizeof one);
        two = _mm512_castsi512_ps(_mm512_set1_epi64(std::int64_t(one)));
      } else {
        double pair;
        std::memcpy(&pair, column + 2 * i, sizeof pair);
        two = _mm512_castpd_ps(_mm512_set1_pd(pair));
      }
      acc[i] = _mm512_fmadd_ps(two, bd, acc[i]);
    }
  }
  // Lanes 0, 2, … (row 2i) to the low half, 1, 3, … (row 2i + 1) to the high half.
  const __m512i split = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 1, 3, 5, 7, 9, 11, 13, 15);
  const __m512 alpha_v = _mm512_set1_ps(alpha), beta_v = _mm512_set1_ps(beta);
#pragma GCC unroll 12
  for (int i = 0; i < P; ++i) {
    __m512 result = _mm512_mul_ps(permute(split, acc[i]), alpha_v);
    float* row = c + Index(2 * i) * ldc;
    const bool second = !(odd && i == P - 1);
    if (beta != 0.0f) {
      const __m256 low = _mm256_maskz_loadu_ps(columns, row);
      const __m256 high = second ? _mm256_maskz_loadu_ps(columns, row + ldc) : _mm256_setzero_ps();
      result = _mm512_fmadd_ps(beta_v, _mm512_insertf32x8(_mm512_castps256_ps512(low), high, 1), result);
    }
    _mm256_mask_storeu_ps(row, columns, low_half(result));
    if (second) _mm256_mask_storeu_ps(row + ldc, columns, _mm512_maskz_extractf32x8_ps(__mmask8(0xFF), result, 1));
  }
}

using RowPairTile = void (*)(int, const float*, Index, const float*, Index, int, float, float, float*, Index);

inline constexpr int row_pair_rows = 24;
inline constexpr auto row_pair_tiles = tile_table<RowPairTile>([](auto rows) { return &row_pair_tile<rows()>; },
                                                               std::make_index_sequence<row_pair_rows>{});

inline void product(int m, int n, int k, float alpha, const float* a, Index rs, Index cs, const float* b, Index ldb,
                    float beta, float* c, Index ldc) noexcept {
  // A row-major A pairs k steps (below 16 of them the pairing cost more than it saved, measured
  // at T = 2, head dim 8); a transposed one pairs rows.
  if (n <= 8 && cs == 1 && k >= 16) {
    for (int i0 = 0; i0 < m; i0 += pair_rows) {
      const int rows = std::min(pair_rows, m - i0);
      pair_tiles[std::size_t(rows - 1)](k, a + i0 * rs, rs, b, ldb, n, alpha, beta, c + Index(i0) * ldc, ldc);
    }
    return;
  }
  if (n <= 8 && rs == 1) {
    for (int i0 = 0; i0 < m; i0 += row_pair_rows) {
      const int rows = std::min(row_pair_rows, m - i0);
      row_pair_tiles[std::size_t(rows - 1)](k, a + i0, cs, b, ldb, n, alpha, beta, c + Index(i0) * ldc, ldc);
    }
    return;
  }
  for (int j0 = 0; j0 < n; j0 += 64) {
    const int width = std::min(64, n - j0), nv = (width + 15) / 16;
    const __mmask16 last = lane_mask(width - 16 * (nv - 1));
    const int rows_per_tile = max_rows(nv);
    for (int i0 = 0; i0 < m; i0 += rows_per_tile) {
      const int rows = std::min(rows_per_tile, m - i0);
      const float* a_tile = a + i0 * rs;
      float* c_tile = c + Index(i0) * ldc + j0;
      const float* b_tile = b + j0;
      switch (nv) {
        case 1: tiles<1>[rows - 1](k, a_tile, rs, cs, b_tile, ldb, last, alpha, beta, c_tile, ldc); break;
        case 2: tiles<2>[rows - 1](k, a_tile, rs, cs, b_tile, ldb, last, alpha, beta, c_tile, ldc); break;
        case 3: tiles<3>[rows - 1](k, a_tile, rs, cs, b_tile, ldb, last, alpha, beta, c_tile, ldc); break;
        default: tiles<4>[rows - 1](k, a_tile, rs, cs, b_tile, ldb, last, alpha, beta, c_tile, ldc); break;
      }
    }
  }
}

}  // namespace avx512
#endif

// C[m × n] = alpha · op(A)[m × k] · B[k × n] + beta · C, all row-major with the given
// strides; beta == 0 overwrites C. (B is never transposed: transpose() it first.)
template <class S>
void product(Trans ta, int m, int n, int k, S alpha, const S* a, int lda, const S* b, int ldb, S beta, S* c,
             int ldc) noexcept {
  if (m <= 0 || n <= 0) return;
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<S, float>) {
    if (k <= 0) {
      gemm<S>(ta, Trans::No, m, n, 0, alpha, a, lda, b, ldb, beta, c, ldc);
      return;
    }
    const Index rs = ta == Trans::No ? lda : 1, cs = ta == Trans::No ? 1 : lda;
    avx512::product(m, n, k, alpha, a, rs, cs, b, ldb, beta, c, ldc);
    return;
  }
#endif
  gemm<S>(ta, Trans::No, m, n, k, alpha, a, lda, b, std::max(ldb, std::max(1, n)), beta, c, ldc);
}

// dst[c, r] = src[r, c] for r < rows, c < cols (dst row stride ldd ≥ rows).
#if defined(__AVX512F__)
// Rows [0, height) (≤ 16) of a block `cols` ≤ 8 wide, transposed (transpose8x8_halves).
inline void transpose16x8(const float* src, int height, int cols, int lds, float* dst, int ldd) noexcept {
  using gcrl::nn::detail::avx512::lane_mask, gcrl::nn::detail::avx512::load_rows_of_8,
      gcrl::nn::detail::avx512::transpose8x8_halves;
  __m512 v[8];
  load_rows_of_8(src, lds, height, cols, v);
  transpose8x8_halves(v);
  const __mmask16 rows = lane_mask(height);
  for (int c = 0; c < cols; ++c) _mm512_mask_storeu_ps(dst + Index(c) * ldd, rows, v[c]);
}
#endif

template <class S>
void transpose(const S* src, int rows, int cols, int lds, S* dst, int ldd) noexcept {
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<S, float>) {
    using gcrl::nn::detail::avx512::lane_mask;
    if (cols <= 8) {  // head dim ≤ 8: two 8 × 8 transposes at once, one in each 256-bit half
      for (int r0 = 0; r0 < rows; r0 += 16) transpose16x8(src + Index(r0) * lds, std::min(16, rows - r0), cols, lds, dst + r0, ldd);
      return;
    }
    for (int r0 = 0; r0 < rows; r0 += 16) {
      const int height = std::min(16, rows - r0);
      for (int c0 = 0; c0 < cols; c0 += 16) {
        const int width = std::min(16, cols - c0);
        __m512 block[16];
        for (int r = 0; r < 16; ++r)
          block[r] = r < height ? _mm512_maskz_loadu_ps(lane_mask(width), src + Index(r0 + r) * lds + c0)
                                : _mm512_setzero_ps();
        gcrl::nn::detail::avx512::transpose16(block);
        for (int c = 0; c < width; ++c) _mm512_mask_storeu_ps(dst + Index(c0 + c) * ldd + r0, lane_mask(height), block[c]);
      }
    }
    return;
  }
#endif
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) dst[Index(c) * ldd + r] = src[Index(r) * lds + c];
}

// ---- softmax pieces ----------------------------------------------------------------------

#if defined(__AVX512F__)
// e^x, 16 lanes, for x ≤ 88: e^x = 2^n · 2^f with n = round(x·log₂e) and f = x·log₂e − n in
// [−½, ½] (one fused multiply-add), 2^f by a degree-5 polynomial fitted for relative error
// (1.8e-7 in float), scaled by 2^n with scalef: 10 instructions for 16 lanes.
// Lanes below ln(FLT_MIN) (−∞ included) give exactly 0, so a hidden score becomes a weight of
// exactly zero; NaN stays NaN.
inline __m512 exp16(__m512 x) noexcept {
  const __mmask16 kept = _mm512_cmp_ps_mask(x, _mm512_set1_ps(-87.33654f), _CMP_NLT_UQ);
  const __m512 log2e = _mm512_set1_ps(1.44269504088896341f);
  const __m512 n =
      _mm512_maskz_roundscale_ps(0xFFFF, _mm512_mul_ps(x, log2e), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  const __m512 f = _mm512_fmsub_ps(x, log2e, n);
  __m512 p = _mm512_set1_ps(1.3268215116e-3f);
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(9.6715111285e-3f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(5.5507216603e-2f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(2.4022242427e-1f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(6.9314700365e-1f));
  p = _mm512_fmadd_ps(p, f, _mm512_set1_ps(1.0f));
  return _mm512_maskz_scalef_ps(kept, p, n);
}

#endif

#if defined(__AVX512F__)
// exp_rows for G rows at once: their dependency chains interleave.
template <int G>
void exp_rows_group(float* p, Index ld, int n, const float* shift, float* sums) noexcept {
  __m512 shifts[G], acc[G];
#pragma GCC unroll 4
  for (int g = 0; g < G; ++g) {
    shifts[g] = _mm512_set1_ps(shift[g] == -std::numeric_limits<float>::infinity() ? 0.0f : shift[g]);
    acc[g] = _mm512_setzero_ps();
  }
  for (int j = 0; j < n; j += 16) {
    const __mmask16 m = avx512::lane_mask(n - j);
#pragma GCC unroll 4
    for (int g = 0; g < G; ++g) {
      float* at = p + g * ld + j;
      const __m512 e = _mm512_maskz_mov_ps(m, exp16(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, at), shifts[g])));
      _mm512_mask_storeu_ps(at, m, e);
      acc[g] = _mm512_add_ps(acc[g], e);
    }
  }
#pragma GCC unroll 4
  for (int g = 0; g < G; ++g) sums[g] = sum16(acc[g]);
}
#endif

// For r < rows: row r (at p + r·ld), entries [0, n) = e^(x − shift[r]), and sums[r] = their
// sum. A shift of −∞ (a fully hidden row, all −∞) gives a row of zeros and a sum of 0.
template <class S>
void exp_rows(S* p, int ld, int rows, int n, const S* shift, S* sums) noexcept {
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<S, float>) {
    int r = 0;
    for (; r + 4 <= rows; r += 4) exp_rows_group<4>(p + Index(r) * ld, ld, n, shift + r, sums + r);
    float* rest = p + Index(r) * ld;
    switch (rows - r) {  // the last one to three rows together too
      case 3: exp_rows_group<3>(rest, ld, n, shift + r, sums + r); break;
      case 2: exp_rows_group<2>(rest, ld, n, shift + r, sums + r); break;
      case 1: exp_rows_group<1>(rest, ld, n, shift + r, sums + r); break;
      default: break;
    }
    return;
  }
#endif
  for (int r = 0; r < rows; ++r) {
    S* row = p + Index(r) * ld;
    const S s = shift[r] == -std::numeric_limits<S>::infinity() ? S(0) : shift[r];
    S sum = 0;
    for (int j = 0; j < n; ++j) {
      row[j] = std::exp(row[j] - s);
      sum += row[j];
    }
    sums[r] = sum;
  }
}

template <class S>
void scale_row(S* row, int n, S factor) noexcept {
  for (int j = 0; j < n; ++j) row[j] *= factor;
}

template <class S>
S dot(const S* a, const S* b, int n) noexcept {
  using Vector = Eigen::Map<const Eigen::Matrix<S, 1, Eigen::Dynamic>>;
  return Vector(a, n).dot(Vector(b, n));
}

// Bit c set when bytes[c] != 0, for c < n ≤ 64.
inline std::uint64_t nonzero_bits(const std::uint8_t* bytes, int n) noexcept {
  if (n <= 0) return 0;
#if defined(__AVX512BW__)
  const __mmask64 lanes = n >= 64 ? ~__mmask64(0) : (__mmask64(1) << n) - 1;
  const __m512i x = _mm512_maskz_loadu_epi8(lanes, bytes);
  return _mm512_test_epi8_mask(x, x);
#else
  std::uint64_t bits = 0;
  for (int c = 0; c < n; ++c) bits |= std::uint64_t(bytes[c] != 0) << c;
  return bits;
#endif
}

#if defined(__AVX512F__)
// The hidden columns of one chunk of at most 64: those at or past `visible`, and those that
// padding or boolean (either null) marks.
inline std::uint64_t hidden_columns(int visible, const std::uint8_t* padding, const std::uint8_t* boolean) noexcept {
  std::uint64_t hidden = visible < 64 ? ~std::uint64_t(0) << visible : 0;
  if (padding != nullptr) hidden |= nonzero_bits(padding, visible);
  if (boolean != nullptr) hidden |= nonzero_bits(boolean, visible);
  return hidden;
}

// One 16-lane step of the masked max: the hidden lanes of `at` become −∞ (stored back only when
// there are any), and the row folds into `best`.
inline __m512 hide_and_fold_max(float* at, __mmask16 lanes, __mmask16 hide, __m512 best) noexcept {
  const __m512 minus_infinity = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  const __m512 x = _mm512_mask_mov_ps(_mm512_maskz_loadu_ps(lanes, at), hide, minus_infinity);
  if (hide != 0) _mm512_mask_storeu_ps(at, lanes, x);
  return _mm512_mask_max_ps(best, lanes, best, x);
}
#endif

// One row of scores: writes −∞ over the hidden ones (columns at or past `end`, and where
// padding or boolean — either null — is nonzero) and returns the row's max (−∞ when all are
// hidden).
template <class S>
S mask_row_max(S* row, int cols, int end, const std::uint8_t* padding, const std::uint8_t* boolean) noexcept {
  constexpr S minus_infinity = -std::numeric_limits<S>::infinity();
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<S, float>) {
    __m512 best = _mm512_set1_ps(minus_infinity);
    for (int c0 = 0; c0 < cols; c0 += 64) {
      const int n = std::min(64, cols - c0), visible = std::clamp(end - c0, 0, n);
      const std::uint64_t hidden = hidden_columns(visible, padding != nullptr ? padding + c0 : nullptr,
                                                  boolean != nullptr ? boolean + c0 : nullptr);
      for (int v = 0; v * 16 < n; ++v)
        best = hide_and_fold_max(row + c0 + 16 * v, avx512::lane_mask(n - v * 16),
                                 __mmask16(hidden >> (16 * v)), best);
    }
    return max16(best);
  }
#endif
  S best = minus_infinity;
  for (int c = 0; c < cols; ++c) {
    if (c >= end || (padding != nullptr && padding[c] != 0) || (boolean != nullptr && boolean[c] != 0)) {
      row[c] = minus_infinity;
    } else {
      best = std::max(best, row[c]);
    }
  }
  return best;
}

#if defined(__AVX512F__)
// The sum and the max of the first `lanes` lanes in every one of them, where the lanes past
// them hold 0 (sum) or −∞ (max): the pairings of sum16 and max16, in their order, less the
// steps whose partners are all past `lanes` (adding 0 or taking the max with −∞ changes
// nothing), so the results are bitwise theirs.
template <class Combine>
__m512 all_lanes(__m512 v, int lanes, Combine combine) noexcept {
  if (lanes > 8) v = combine(v, _mm512_maskz_shuffle_f32x4(0xFFFF, v, v, _MM_SHUFFLE(1, 0, 3, 2)));
  if (lanes > 4) v = combine(v, _mm512_maskz_shuffle_f32x4(0xFFFF, v, v, _MM_SHUFFLE(2, 3, 0, 1)));
  if (lanes > 2) v = combine(v, _mm512_maskz_permute_ps(0xFFFF, v, _MM_SHUFFLE(1, 0, 3, 2)));
  if (lanes > 1) v = combine(v, _mm512_maskz_permute_ps(0xFFFF, v, _MM_SHUFFLE(2, 3, 0, 1)));
  return v;
}
inline __m512 all_lanes_sum(__m512 v, int lanes) noexcept {
  return all_lanes(v, lanes, [](__m512 a, __m512 b) { return _mm512_add_ps(a, b); });
}
inline __m512 all_lanes_max(__m512 v, int lanes) noexcept {
  return all_lanes(v, lanes, [](__m512 a, __m512 b) { return _mm512_max_ps(a, b); });
}

// The softmax, in place, of G rows (row stride ld) of at most 16 columns, row j hiding the
// columns hidden[j]: each row is one vector, loaded and stored once, where the masked max,
// exp_rows and the scaling make three passes. The same operations in the same order as
// those three, so the weights are bitwise theirs. A fully hidden row becomes zeros.
template <int G>
void softmax_narrow_group(float* p, Index ld, int cols, const std::uint64_t* hidden) noexcept {
  const __mmask16 lanes = avx512::lane_mask(cols);
  const __m512 minus_infinity = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  __m512 x[G], e[G];
#pragma GCC unroll 4
  for (int j = 0; j < G; ++j)
    x[j] = _mm512_mask_loadu_ps(minus_infinity, lanes & ~__mmask16(hidden[j]), p + Index(j) * ld);
#pragma GCC unroll 4
  for (int j = 0; j < G; ++j) {
    const __m512 best = all_lanes_max(x[j], cols);
    const __m512 shift = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(best, minus_infinity, _CMP_NEQ_UQ), best);
    e[j] = exp16(_mm512_sub_ps(x[j], shift));
  }
#pragma GCC unroll 4
  for (int j = 0; j < G; ++j) {
    const __m512 sum = all_lanes_sum(e[j], cols);
    const __mmask16 any = _mm512_cmp_ps_mask(sum, _mm512_setzero_ps(), _CMP_NEQ_UQ);
    const __m512 scaled = _mm512_mask_mul_ps(e[j], any, e[j], _mm512_div_ps(_mm512_set1_ps(1.0f), sum));
    _mm512_mask_storeu_ps(p + Index(j) * ld, lanes, scaled);
  }
}

// softmax_narrow_group over `rows` rows of at most 16 columns, row r hiding hidden_of(r).
template <class HiddenOf>
void softmax_narrow_rows(float* p, Index ld, int rows, int cols, HiddenOf&& hidden_of) noexcept {
  std::uint64_t hidden[4];
  for (int r = 0; r < rows; r += 4) {
    const int group = std::min(4, rows - r);
    for (int j = 0; j < group; ++j) hidden[j] = hidden_of(r + j);
    float* at = p + Index(r) * ld;
    switch (group) {
      case 4: softmax_narrow_group<4>(at, ld, cols, hidden); break;
      case 3: softmax_narrow_group<3>(at, ld, cols, hidden); break;
      case 2: softmax_narrow_group<2>(at, ld, cols, hidden); break;
      default: softmax_narrow_group<1>(at, ld, cols, hidden); break;
    }
  }
}

// The masked max of G rows (row stride ld, at most 64 columns), row j with hidden columns
// hidden[j], into out[0, G). One row's max is a chain of dependent steps ending in a
// horizontal reduction; at 2–60 keys that chain is the cost, so the G chains go together.
template <int G>
void masked_max_group(float* p, Index ld, int cols, const std::uint64_t* hidden, float* out) noexcept {
  __m512 best[G];
#pragma GCC unroll 4
  for (int j = 0; j < G; ++j) best[j] = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  for (int v = 0; v * 16 < cols; ++v) {
    const __mmask16 lanes = avx512::lane_mask(cols - v * 16);
#pragma GCC unroll 4
    for (int j = 0; j < G; ++j)
      best[j] = hide_and_fold_max(p + Index(j) * ld + 16 * v, lanes, __mmask16(hidden[j] >> (16 * v)), best[j]);
  }
#pragma GCC unroll 4
  for (int j = 0; j < G; ++j) out[j] = max16(best[j]);
}

// masked_max_group over `rows` rows of at most 64 columns, row r hiding hidden_of(r): four
// at a time, and the last one to three together. (The same loop as softmax_narrow_rows': one
// helper taking the group step as a generic lambda measured 4–5% slower at T = 20.)
template <class HiddenOf>
void masked_rows_max(float* p, Index ld, int rows, int cols, HiddenOf&& hidden_of, float* out) noexcept {
  std::uint64_t hidden[4];
  for (int r = 0; r < rows; r += 4) {
    const int group = std::min(4, rows - r);
    for (int j = 0; j < group; ++j) hidden[j] = hidden_of(r + j);
    float* at = p + Index(r) * ld;
    switch (group) {
      case 4: masked_max_group<4>(at, ld, cols, hidden, out + r); break;
      case 3: masked_max_group<3>(at, ld, cols, hidden, out + r); break;
      case 2: masked_max_group<2>(at, ld, cols, hidden, out + r); break;
      default: masked_max_group<1>(at, ld, cols, hidden, out + r); break;
    }
  }
}
#endif

// ---- dropout bits ------------------------------------------------------------------------

// Attention dropout: a counter-based keep/drop bit of the seed and the weight's position, so the
// same bits come back in the backward and in any tiling. The hash is 32-bit (Wellons'
// lowbias32 over the position's low word plus a key of the seed and its high word), so sixteen
// weights go through one vector of multiplies.
struct DropoutBits {
  std::uint64_t seed = 0;
  std::uint32_t threshold = 0;  // keep when the hash is ≥ threshold
  double scale = 1.0;           // 1/(1 − p)
  bool active = false;

  DropoutBits(double probability, std::uint64_t seed_)
      : seed(seed_),
        threshold(static_cast<std::uint32_t>(std::min(probability * 4294967296.0 + 0.5, 4294967295.0))),
        scale(probability < 1.0 ? 1.0 / (1.0 - probability) : 0.0), active(probability > 0.0) {}

  static constexpr std::uint32_t mix(std::uint32_t x) noexcept {
    x ^= x >> 16;
    x *= 0x7feb352dU;
    x ^= x >> 15;
    x *= 0x846ca68bU;
    x ^= x >> 16;
    return x;
  }
  // The key of the positions whose high word (after the +1 below) is `high`.
  std::uint32_t key(std::uint64_t high) const noexcept {
    return mix(std::uint32_t(seed) ^ mix(std::uint32_t(seed >> 32) + std::uint32_t(high) + 0x9e3779b9U));
  }
  bool keep(std::uint64_t position) const noexcept {
    const std::uint64_t p = position + 1;
    return mix(std::uint32_t(p) + key(p >> 32)) >= threshold;
  }
  // out[r, c] = in[r, c] · (kept ? scale : 0) for the tile at query i0, key j0 of item `item`
  // (out may be in). columns, when not null, holds the original key position of each column
  // (compacted keys), so a weight keeps its bit whatever the key layout.
  template <class S>
  void apply(const S* in, int ldi, S* out, int ldo, int rows, int cols, int item, int i0, int j0, int tq, int tk,
             const S* columns = nullptr) const noexcept {
    apply_tile<false>(const_cast<S*>(in), ldi, out, ldo, rows, cols, item, i0, j0, tq, tk, columns);
  }
  // apply, and also marks each dropped weight of `in` (all ≥ 0: softmax weights) by flipping its
  // sign, so a backward reads the bits back from the saved weights (kept_weights, dropped_gradient)
  // instead of hashing them again. out must not be in.
  template <class S>
  void apply_and_mark(S* in, int ldi, S* out, int ldo, int rows, int cols, int item, int i0, int j0, int tq, int tk,
                      const S* columns = nullptr) const noexcept {
    apply_tile<true>(in, ldi, out, ldo, rows, cols, item, i0, j0, tq, tk, columns);
  }

  // From weights marked by apply_and_mark: out[r, c] = the dropped-out weight (0 or w·scale).
  template <class S>
  void kept_weights(const S* marked, int ldm, S* out, int ldo, int rows, int cols) const noexcept {
    const S kept = S(scale);
    for (int r = 0; r < rows; ++r) {
      const S* w = marked + Index(r) * ldm;
      S* dst = out + Index(r) * ldo;
      int c = 0;
#if defined(__AVX512F__)
      // Rows are 20–60 keys here: two masked vectors, where the compiler's loop ends in a
      // scalar tail.
      if constexpr (std::is_same_v<S, float>) {
        const __m512 kept16 = _mm512_set1_ps(kept);
        for (; c < cols; c += 16) {
          const __mmask16 valid = avx512::lane_mask(cols - c);
          const __m512 weight = _mm512_maskz_loadu_ps(valid, w + c);
          const __mmask16 dropped = _mm512_cmplt_epi32_mask(_mm512_castps_si512(weight), _mm512_setzero_si512());
          _mm512_mask_storeu_ps(dst + c, valid, _mm512_maskz_mul_ps(__mmask16(~dropped), weight, kept16));
        }
      }
#endif
      for (; c < cols; ++c) dst[c] = std::signbit(w[c]) ? S(0) : w[c] * kept;
    }
  }
  // The softmax backward through dropout, from marked weights: given dP of the dropped-out
  // weights in row, row[c] = |w[c]| · (dP[c]·(kept ? scale : 0) − delta).
  template <class S>
  void dropped_gradient(const S* marked, S* row, int cols, S delta) const noexcept {
    const S kept = S(scale);
    int c = 0;
#if defined(__AVX512F__)
    if constexpr (std::is_same_v<S, float>) {
      const __m512 kept16 = _mm512_set1_ps(kept), delta16 = _mm512_set1_ps(delta);
      for (; c < cols; c += 16) {
        const __mmask16 valid = avx512::lane_mask(cols - c);
        const __m512 w = _mm512_maskz_loadu_ps(valid, marked + c);
        const __mmask16 dropped = _mm512_cmplt_epi32_mask(_mm512_castps_si512(w), _mm512_setzero_si512());
        const __m512 d_weight = _mm512_maskz_mul_ps(__mmask16(~dropped), _mm512_maskz_loadu_ps(valid, row + c), kept16);
        _mm512_mask_storeu_ps(row + c, valid, _mm512_mul_ps(_mm512_abs_ps(w), _mm512_sub_ps(d_weight, delta16)));
      }
    }
#endif
    for (; c < cols; ++c) {
      const S w = marked[c];
      row[c] = std::abs(w) * ((std::signbit(w) ? S(0) : row[c] * kept) - delta);
    }
  }

 private:
  template <bool Mark, class S>
  void apply_tile(S* in, int ldi, S* out, int ldo, int rows, int cols, int item, int i0, int j0, int tq, int tk,
                  const S* columns) const noexcept {
    const S kept = S(scale);
    for (int r = 0; r < rows; ++r) {
      const std::uint64_t row = (std::uint64_t(item) * std::uint64_t(tq) + std::uint64_t(i0 + r)) * std::uint64_t(tk);
      S* src = in + Index(r) * ldi;
      S* dst = out + Index(r) * ldo;
      int c = 0;
#if defined(__AVX512F__)
      // Every key of the row shares the high word: sixteen at a time, the tail masked.
      if constexpr (std::is_same_v<S, float>) {
        if (((row + 1) >> 32) == ((row + 1 + std::uint64_t(tk)) >> 32)) {
          const __m512i lanes = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
          const __m512i base = _mm512_set1_epi32(int(std::uint32_t(row + 1) + key((row + 1) >> 32)));
          const __m512i m1 = _mm512_set1_epi32(int(0x7feb352dU)), m2 = _mm512_set1_epi32(int(0x846ca68bU));
          const __m512i limit = _mm512_set1_epi32(int(threshold));
          const __m512 kept16 = _mm512_set1_ps(kept);
          for (; c < cols; c += 16) {
            const __mmask16 valid = cols - c >= 16 ? __mmask16(0xFFFF) : __mmask16((1U << (cols - c)) - 1U);
            const __m512i k = columns != nullptr
                                  ? _mm512_cvttps_epu32(_mm512_maskz_loadu_ps(valid, columns + c))
                                  : _mm512_add_epi32(_mm512_set1_epi32(j0 + c), lanes);
            __m512i x = _mm512_add_epi32(k, base);
            x = _mm512_mullo_epi32(_mm512_xor_si512(x, _mm512_srli_epi32(x, 16)), m1);
            x = _mm512_mullo_epi32(_mm512_xor_si512(x, _mm512_srli_epi32(x, 15)), m2);
            x = _mm512_xor_si512(x, _mm512_srli_epi32(x, 16));
            const __mmask16 keep_mask = _mm512_cmpge_epu32_mask(x, limit);
            const __m512 weights = _mm512_maskz_loadu_ps(valid, src + c);
            _mm512_mask_storeu_ps(dst + c, valid, _mm512_maskz_mul_ps(keep_mask, weights, kept16));
            if constexpr (Mark) {
              const __m512i sign = _mm512_set1_epi32(std::int32_t(0x80000000U));
              _mm512_mask_storeu_ps(src + c, __mmask16(valid & ~keep_mask),
                                    _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(weights), sign)));
            }
          }
        }
      }
#endif
      for (; c < cols; ++c) {
        const std::uint64_t key_position = columns != nullptr ? std::uint64_t(columns[c]) : std::uint64_t(j0 + c);
        const bool keeps = keep(row + key_position);
        dst[c] = keeps ? src[c] * kept : S(0);
        if constexpr (Mark) {
          if (!keeps) src[c] = -src[c];
        }
      }
    }
  }
};

}  // namespace gcrl::nn::attention::detail
