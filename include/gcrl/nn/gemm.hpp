// gcrl::nn::gemm: the library's own matrix product on row-major matrices,
//   C[m×n] = alpha · op(A)[m×k] · op(B)[k×n] + beta · C.
//
// Why not Eigen's product: Eigen allocates its packing buffers on every call, and on the
// target machines the first touch of each fresh page costs ~10 µs, which made a 256×400×400
// product 3–4× slower than its arithmetic (docs in ../shared/reference/build_notes.md).
// Here the packing buffers belong to the calling thread (or pool worker), grow to the
// largest size seen and are then reused, so a steady-state call allocates nothing.
//
// For float with AVX-512 the product is the classic Goto/BLIS scheme: op(B) is packed into
// k×NR column slivers (the transposed case through 16×16 in-register transposes), op(A) is
// read in place when it is row-major and packed k-major when it is transposed, and a
// register-blocked MR×NR FMA micro-kernel (6×64: 24 accumulators) computes each C tile,
// with masked loads/stores for the edge tiles. Narrow products (a 9-wide output layer, a
// 4-wide input layer's weight gradient) use other tiles, or compute Cᵀ, so the FMA pipes
// still see enough independent accumulators (gemm_serial_dispatch). Products with at most 4
// rows (batch-1 inference: x·Wᵀ as dot products with W's rows, no packing) or 4 columns
// (computed as Cᵀ the same way) read B in place (gemm_few_rows_or_columns). Every other case
// (double, no AVX-512) runs a plain loop that is correct and allocation-free but not fast.
//
// Threads: set_num_threads(2) makes large enough products split their columns (or rows)
// between the caller and a persistent worker (thread_pool.hpp).
#pragma once

#include <algorithm>
#include <array>
#include <atomic>
#include <cassert>
#include <cstddef>
#include <cstdint>
#include <new>
#include <type_traits>
#include <utility>

#include "gcrl/nn/thread_pool.hpp"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace gcrl::nn {

enum class Trans : bool { No = false, Yes = true };

namespace detail {
inline void allocate_thread_workspace();
}

// Threads used by gemm (the caller included); a persistent pool, resized here only.
// Not to be called while another thread is inside gemm.
inline void set_num_threads(int n) {
  detail::ThreadPool::instance().resize(std::clamp(n, 1, 64), &detail::allocate_thread_workspace);
}
inline int num_threads() { return detail::ThreadPool::instance().size(); }

namespace detail {

using Index = std::ptrdiff_t;

// C = beta·C, where beta == 0 overwrites (NaN included) as BLAS does.
template <class S>
void scale_matrix(int m, int n, S beta, S* c, Index ldc) noexcept {
  if (beta == S(1)) return;
  for (Index i = 0; i < m; ++i) {
    S* row = c + i * ldc;
    if (beta == S(0)) {
      std::fill(row, row + n, S(0));
    } else {
      for (Index j = 0; j < n; ++j) row[j] *= beta;
    }
  }
}

// The portable path (double, or float without AVX-512): plain loops in the order that keeps
// the innermost loop contiguous; correct and allocation-free, not tuned.
template <class S>
void gemm_reference(Trans ta, Trans tb, int m, int n, int k, S alpha, const S* a, Index lda,
                    const S* b, Index ldb, S beta, S* c, Index ldc) noexcept {
  scale_matrix(m, n, beta, c, ldc);
  if (k == 0 || alpha == S(0)) return;
  auto a_at = [&](Index i, Index p) { return ta == Trans::No ? a[i * lda + p] : a[p * lda + i]; };
  for (Index i = 0; i < m; ++i) {
    S* row = c + i * ldc;
    if (tb == Trans::No) {
      for (Index p = 0; p < k; ++p) {
        const S scaled = alpha * a_at(i, p);
        const S* b_row = b + p * ldb;
        for (Index j = 0; j < n; ++j) row[j] += scaled * b_row[j];
      }
    } else {
      for (Index j = 0; j < n; ++j) {
        const S* b_row = b + j * ldb;
        S sum = 0;
        for (Index p = 0; p < k; ++p) sum += a_at(i, p) * b_row[p];
        row[j] += alpha * sum;
      }
    }
  }
}

// Counts (re)allocations of packing buffers, so a test can prove the steady state has none.
inline std::atomic<long>& workspace_allocations() noexcept {
  static std::atomic<long> count{0};
  return count;
}

// Packing buffer floats per thread: the cache blocking (kc ≤ 256, nc ≤ 512, mc ≤ 240, see
// avx512::gemm_serial) bounds what any product needs, so each thread allocates once, at
// its first product or when the pool starts it, and never again. Untouched pages of it
// cost nothing.
inline constexpr std::size_t workspace_floats = std::size_t(512 + 64 + 240 + 24) * 256;

// One thread's packing buffer: 64-byte aligned, allocated once (grown, should a caller
// ever ask for more than workspace_floats), never shrunk.
class Workspace {
 public:
  Workspace() = default;
  Workspace(const Workspace&) = delete;
  Workspace& operator=(const Workspace&) = delete;
  ~Workspace() { release(); }

  float* get(std::size_t floats) {
    if (data_ == nullptr || floats > capacity_) {
      release();
      const std::size_t size = std::max(floats, workspace_floats);
      data_ = static_cast<float*>(::operator new(size * sizeof(float), std::align_val_t{64}));
      capacity_ = size;
      workspace_allocations().fetch_add(1, std::memory_order_relaxed);
    }
    return data_;
  }

 private:
  void release() noexcept {
    if (data_ != nullptr) ::operator delete(data_, std::align_val_t{64});
    data_ = nullptr;
    capacity_ = 0;
  }
  float* data_ = nullptr;
  std::size_t capacity_ = 0;
};

inline Workspace& thread_workspace() {
  thread_local Workspace workspace;
  return workspace;
}

inline void allocate_thread_workspace() { (void)thread_workspace().get(0); }

#if defined(__AVX512F__)
namespace avx512 {

constexpr int lanes = 16;

// Cache blocking: a B sliver (kc × 64 floats) is reused across all row tiles, A row blocks
// stream from L2; kc bounds the sliver, nc and mc bound the packed panels (L2-sized).
constexpr int kc_max = 256;
constexpr int nc_max = 512;
constexpr int mc_max = 240;
// Largest B panel (nc rounded up to a sliver) plus largest A panel (mc rounded up to a tile).
static_assert(std::size_t(nc_max + 64 + mc_max + 24) * kc_max <= workspace_floats);

inline __mmask16 lane_mask(int count) noexcept {
  return count >= lanes ? __mmask16(0xFFFF) : count <= 0 ? __mmask16(0) : __mmask16((1u << count) - 1u);
}

// The two halves of a vector, and the sum and the max of its 16 lanes (sum16 pairs the lanes
// as _mm512_reduce_add_ps does, in the same order, so its sums are bitwise that one's). GCC
// 12 warns -Wuninitialized on every unmasked cast, extract, unpack, shuffle and permute and on
// _mm512_reduce_add_ps, through their internal _mm*_undefined_* (bug 105593); their maskz
// forms with a full mask compile to the same instructions and do not warn, so this file and
// its users take those.
inline __m256 low_half(__m512 v) noexcept {
  return _mm256_castpd_ps(_mm512_maskz_extractf64x4_pd(0xFF, _mm512_castps_pd(v), 0));
}
inline __m256 high_half(__m512 v) noexcept {
  return _mm256_castpd_ps(_mm512_maskz_extractf64x4_pd(0xFF, _mm512_castps_pd(v), 1));
}
inline float sum16(__m512 v) noexcept {
  const __m256 s = _mm256_add_ps(low_half(v), high_half(v));
  __m128 t = _mm_add_ps(_mm256_castps256_ps128(s), _mm256_extractf128_ps(s, 1));
  t = _mm_add_ps(t, _mm_movehl_ps(t, t));
  t = _mm_add_ss(t, _mm_movehdup_ps(t));
  return _mm_cvtss_f32(t);
}
inline float max16(__m512 v) noexcept {
  const __m256 s = _mm256_max_ps(low_half(v), high_half(v));
  __m128 t = _mm_max_ps(_mm256_castps256_ps128(s), _mm256_extractf128_ps(s, 1));
  t = _mm_max_ps(t, _mm_movehl_ps(t, t));
  t = _mm_max_ss(t, _mm_movehdup_ps(t));
  return _mm_cvtss_f32(t);
}

// 16×16 transpose in registers: rows[t][q] -> rows[q][t] (in the maskz forms, as above).
inline void transpose16(__m512 rows[16]) noexcept {
  constexpr __mmask16 all = 0xFFFF;
  __m512 t[16];
  for (int r = 0; r < 16; r += 2) {
    t[r] = _mm512_maskz_unpacklo_ps(all, rows[r], rows[r + 1]);
    t[r + 1] = _mm512_maskz_unpackhi_ps(all, rows[r], rows[r + 1]);
  }
  __m512 u[16];  // u[4g+q]: per 128-bit lane L, column 4L+q of rows 4g..4g+3
  for (int g = 0; g < 4; ++g) {
    u[4 * g + 0] = _mm512_maskz_shuffle_ps(all, t[4 * g], t[4 * g + 2], 0x44);
    u[4 * g + 1] = _mm512_maskz_shuffle_ps(all, t[4 * g], t[4 * g + 2], 0xEE);
    u[4 * g + 2] = _mm512_maskz_shuffle_ps(all, t[4 * g + 1], t[4 * g + 3], 0x44);
    u[4 * g + 3] = _mm512_maskz_shuffle_ps(all, t[4 * g + 1], t[4 * g + 3], 0xEE);
  }
  for (int q = 0; q < 4; ++q) {
    const __m512 v0 = _mm512_maskz_shuffle_f32x4(all, u[q], u[4 + q], 0x88);
    const __m512 w0 = _mm512_maskz_shuffle_f32x4(all, u[q], u[4 + q], 0xDD);
    const __m512 v1 = _mm512_maskz_shuffle_f32x4(all, u[8 + q], u[12 + q], 0x88);
    const __m512 w1 = _mm512_maskz_shuffle_f32x4(all, u[8 + q], u[12 + q], 0xDD);
    rows[q] = _mm512_maskz_shuffle_f32x4(all, v0, v1, 0x88);
    rows[8 + q] = _mm512_maskz_shuffle_f32x4(all, v0, v1, 0xDD);
    rows[4 + q] = _mm512_maskz_shuffle_f32x4(all, w0, w1, 0x88);
    rows[12 + q] = _mm512_maskz_shuffle_f32x4(all, w0, w1, 0xDD);
  }
}

// Two 8 × 8 transposes at once, one in each 256-bit half: v[r] holds rows r and 8 + r of a
// 16 × 8 block (low and high half); afterwards v[c] holds column c of all 16 rows (lane i =
// row i). The same call turns columns back into rows. The in-lane steps of an 8 × 8 transpose
// (unpack, shuffle) act on both halves together, and one cross-lane step per output joins
// them: 24 shuffles, where a 16 × 16 transpose takes 64.
inline void transpose8x8_halves(__m512 (&v)[8]) noexcept {
  __m512 t[8];
#pragma GCC unroll 4
  for (int r = 0; r < 8; r += 2) {
    t[r] = _mm512_maskz_unpacklo_ps(0xFFFF, v[r], v[r + 1]);
    t[r + 1] = _mm512_maskz_unpackhi_ps(0xFFFF, v[r], v[r + 1]);
  }
  __m512 u[8];
#pragma GCC unroll 2
  for (int r = 0; r < 8; r += 4) {
    u[r] = _mm512_maskz_shuffle_ps(0xFFFF, t[r], t[r + 2], 0x44);
    u[r + 1] = _mm512_maskz_shuffle_ps(0xFFFF, t[r], t[r + 2], 0xee);
    u[r + 2] = _mm512_maskz_shuffle_ps(0xFFFF, t[r + 1], t[r + 3], 0x44);
    u[r + 3] = _mm512_maskz_shuffle_ps(0xFFFF, t[r + 1], t[r + 3], 0xee);
  }
  // Column c < 4 joins 128-bit lane 0 of u[c] and of u[4 + c] (lane 2 in the high half);
  // c ≥ 4 joins lanes 1 (and 3).
  const __m512i low_lanes = _mm512_setr_epi32(0, 1, 2, 3, 16, 17, 18, 19, 8, 9, 10, 11, 24, 25, 26, 27);
  const __m512i high_lanes = _mm512_setr_epi32(4, 5, 6, 7, 20, 21, 22, 23, 12, 13, 14, 15, 28, 29, 30, 31);
#pragma GCC unroll 4
  for (int c = 0; c < 4; ++c) {
    v[c] = _mm512_permutex2var_ps(u[c], low_lanes, u[4 + c]);
    v[4 + c] = _mm512_permutex2var_ps(u[c], high_lanes, u[4 + c]);
  }
}

// Rows [0, height) (≤ 16) of `src` (8 floats each, row stride lds; `width` of them read, the
// rest zero) as transpose8x8_halves expects them.
inline void load_rows_of_8(const float* src, Index lds, int height, int width, __m512 (&v)[8]) noexcept {
  const __mmask8 columns = __mmask8(lane_mask(width));
  auto row = [&](int r) { return r < height ? _mm256_maskz_loadu_ps(columns, src + r * lds) : _mm256_setzero_ps(); };
#pragma GCC unroll 8
  for (int r = 0; r < 8; ++r) v[r] = _mm512_insertf32x8(_mm512_castps256_ps512(row(r)), row(8 + r), 1);
}

// The inverse of load_rows_of_8 after a transpose back: rows [0, height) to `dst`.
inline void store_rows_of_8(const __m512 (&v)[8], int height, float* dst, Index ldd) noexcept {
#pragma GCC unroll 8
  for (int r = 0; r < 8; ++r) {
    if (r < height) _mm256_storeu_ps(dst + r * ldd, low_half(v[r]));
    if (8 + r < height) _mm256_storeu_ps(dst + (8 + r) * ldd, high_half(v[r]));
  }
}

// Packs op(B)[p0:p0+kc, j0:j0+nc] into slivers of NR columns. Sliver s starts at
// out + s·kc·NR and holds kc rows of its width rounded up to 16 (FullWidth: to NR),
// zero-padded, so the micro-kernel reads it with aligned full-vector loads.
template <int NR, bool FullWidth>
void pack_b(Trans tb, const float* b, Index ldb, Index p0, int kc, Index j0, int nc,
            float* out) noexcept {
  for (int s = 0; s * NR < nc; ++s) {
    const int width = std::min(NR, nc - s * NR);
    const int vectors = FullWidth ? NR / lanes : (width + lanes - 1) / lanes;
    const int stride = vectors * lanes;
    float* dst = out + Index(s) * kc * NR;
    const Index col = j0 + Index(s) * NR;
    if (tb == Trans::No) {  // op(B)(p, j) = b[p·ldb + j]: rows are already contiguous
      const float* src = b + p0 * ldb + col;
      for (int p = 0; p < kc; ++p) {
        for (int v = 0; v < vectors; ++v) {
          const __m512 x = _mm512_maskz_loadu_ps(lane_mask(width - v * lanes), src + v * lanes);
          _mm512_store_ps(dst + v * lanes, x);
        }
        src += ldb;
        dst += stride;
      }
    } else {  // op(B)(p, j) = b[j·ldb + p]: transpose 16×16 blocks
      for (int v = 0; v < vectors; ++v) {
        const int rows = std::min(lanes, width - v * lanes);
        const float* src = b + (col + v * lanes) * ldb + p0;
        for (int pp = 0; pp < kc; pp += lanes) {
          const int depth = std::min(lanes, kc - pp);
          const __mmask16 mask = lane_mask(depth);
          __m512 block[16];
          for (int t = 0; t < 16; ++t) {
            block[t] = t < rows ? _mm512_maskz_loadu_ps(mask, src + t * ldb + pp) : _mm512_setzero_ps();
          }
          transpose16(block);
          for (int q = 0; q < depth; ++q) _mm512_store_ps(dst + Index(pp + q) * stride + v * lanes, block[q]);
        }
      }
    }
  }
}

// Packs op(A)[i0:i0+mc, p0:p0+kc] for op(A) = Aᵀ (A stored k×m) into k-major slivers of MR
// rows: sliver r starts at out + r·kc·MR, element (i, p) at [p·MR + i]; the rows past mc
// of the last sliver are zero.
template <int MR>
void pack_a_transposed(const float* a, Index lda, Index p0, int kc, Index i0, int mc, float* out) noexcept {
  for (int r = 0; r * MR < mc; ++r) {
    const int rows = std::min(MR, mc - r * MR);
    const float* src = a + p0 * lda + i0 + r * MR;
    float* dst = out + Index(r) * kc * MR;
    for (int p = 0; p < kc; ++p) {
      for (int i = 0; i < MR; i += lanes) {
        const __mmask16 load_mask = lane_mask(rows - i), store_mask = lane_mask(MR - i);
        _mm512_mask_storeu_ps(dst + i, store_mask, _mm512_maskz_loadu_ps(load_mask, src + i));
      }
      src += lda;
      dst += MR;
    }
  }
}

// The same k-major layout for one sliver of rows < MR of a row-major A, zero-padded to MR
// rows (the edge tile of a kernel that always computes MR rows).
template <int MR>
void pack_a_rows(const float* a, Index lda, int kc, int rows, float* out) noexcept {
  for (int p = 0; p < kc; ++p) {
    for (int i = 0; i < MR; ++i) out[Index(p) * MR + i] = i < rows ? a[i * lda + p] : 0.0f;
  }
}

// C[0:c_rows, 0:tile_rows] = alpha·tileᵀ + beta·C for a tile of Cᵀ (tile_rows ≤ 16 rows
// with row stride `stride`): the write-back of the Cᵀ kernels, shared by all of them to
// keep their code small.
inline void store_transposed(const float* tile, int stride, int tile_rows, int c_rows, float* c, Index ldc,
                             float alpha, float beta) noexcept {
  const __mmask16 row_mask = lane_mask(tile_rows);
  const __m512 alpha_v = _mm512_set1_ps(alpha), beta_v = _mm512_set1_ps(beta);
  for (int l0 = 0; l0 < c_rows; l0 += lanes) {
    __m512 block[16];
    for (int t = 0; t < 16; ++t) block[t] = t < tile_rows ? _mm512_load_ps(tile + t * stride + l0) : _mm512_setzero_ps();
    transpose16(block);
    const int count = std::min(lanes, c_rows - l0);
    for (int l = 0; l < count; ++l) {
      float* row = c + Index(l0 + l) * ldc;
      __m512 result = _mm512_mul_ps(block[l], alpha_v);
      if (beta != 0.0f) result = _mm512_fmadd_ps(beta_v, _mm512_maskz_loadu_ps(row_mask, row), result);
      _mm512_mask_storeu_ps(row, row_mask, result);
    }
  }
}

using Kernel = void (*)(int kc, const float* a, Index lda, const float* b, float* c, Index ldc,
                        float alpha, float beta, __mmask16 last_mask, int limit) noexcept;

// One Rows×(NV·16) tile of C: acc = op(A)[tile rows, :kc] · Bsliver, then
// C = alpha·acc + beta·C (beta == 0: C is not read). APacked: a is a k-major sliver with
// row stride MRPack; otherwise a points into row-major A with row stride lda.
// The last of the NV column vectors is stored under last_mask.
// TransC: the tile is of Cᵀ (the narrow-product path below), so it is transposed in
// registers and stored as NV·16 rows of C with Rows ≤ 16 elements each.
// limit: of the Rows computed, how many are stored (< Rows only in the edge tile of a
// kernel instantiated for its full height alone, whose packed A is zero-padded); for
// TransC, how many of the NV·16 columns (rows of C) are stored.
template <int Rows, int NV, bool APacked, int MRPack, bool TransC>
void micro_kernel(int kc, const float* a, Index lda, const float* b, float* c, Index ldc,
                  float alpha, float beta, __mmask16 last_mask, int limit) noexcept {
  __m512 acc[Rows][NV];
#pragma GCC unroll 32
  for (int i = 0; i < Rows; ++i) {
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) acc[i][v] = _mm512_setzero_ps();
  }
  if constexpr (APacked) {
    for (int p = 0; p < kc; ++p) {
      __m512 bv[NV];
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) bv[v] = _mm512_load_ps(b + v * lanes);
#pragma GCC unroll 32
      for (int i = 0; i < Rows; ++i) {
        const __m512 av = _mm512_set1_ps(a[i]);
#pragma GCC unroll 4
        for (int v = 0; v < NV; ++v) acc[i][v] = _mm512_fmadd_ps(av, bv[v], acc[i][v]);
      }
      a += MRPack;
      b += NV * lanes;
    }
  } else {
    for (int p = 0; p < kc; ++p) {
      __m512 bv[NV];
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) bv[v] = _mm512_load_ps(b + v * lanes);
#pragma GCC unroll 32
      for (int i = 0; i < Rows; ++i) {
        const __m512 av = _mm512_set1_ps(a[i * lda + p]);
#pragma GCC unroll 4
        for (int v = 0; v < NV; ++v) acc[i][v] = _mm512_fmadd_ps(av, bv[v], acc[i][v]);
      }
      b += NV * lanes;
    }
  }
  const __m512 alpha_v = _mm512_set1_ps(alpha);
  const __m512 beta_v = _mm512_set1_ps(beta);
  if constexpr (TransC) {
    static_assert(Rows <= lanes);
    (void)last_mask;
    alignas(64) float tile[Rows * NV * lanes];
#pragma GCC unroll 32
    for (int i = 0; i < Rows; ++i) {
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) _mm512_store_ps(tile + (i * NV + v) * lanes, acc[i][v]);
    }
    store_transposed(tile, NV * lanes, Rows, limit, c, ldc, alpha, beta);
    return;
  }
#pragma GCC unroll 32
  for (int i = 0; i < Rows; ++i) {
    if (i >= limit) break;
    float* row = c + i * ldc;
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) {
      const __mmask16 mask = v == NV - 1 ? last_mask : __mmask16(0xFFFF);
      __m512 result = _mm512_mul_ps(acc[i][v], alpha_v);
      if (beta != 0.0f) result = _mm512_fmadd_ps(beta_v, _mm512_maskz_loadu_ps(mask, row + v * lanes), result);
      _mm512_mask_storeu_ps(row + v * lanes, mask, result);
    }
  }
}

// kernels[(rows-RowsMin)·widths + (vectors-NVMin)]: a kernel for every tile height in
// [RowsMin, MR] and width in [NVMin, NVMax] vectors. Each costs ~1–2 KiB of code and
// its share of compile time, so the tables hold only the shapes a dispatch produces.
template <int MR, int RowsMin, int NVMin, int NVMax, bool APacked, bool TransC, std::size_t... I>
constexpr std::array<Kernel, sizeof...(I)> make_kernels(std::index_sequence<I...>) noexcept {
  constexpr int widths = NVMax - NVMin + 1;
  return {&micro_kernel<RowsMin + int(I) / widths, NVMin + int(I) % widths, APacked, MR, TransC>...};
}
template <int MR, int RowsMin, int NVMin, int NVMax, bool APacked, bool TransC>
inline constexpr auto kernels = make_kernels<MR, RowsMin, NVMin, NVMax, APacked, TransC>(
    std::make_index_sequence<(MR - RowsMin + 1) * (NVMax - NVMin + 1)>{});

// The single-threaded product with an MR×(NVMax·16) register tile. Edge tiles of height
// in [RowsMin, MR) get their own kernels; with RowsMin == MR, they are computed at full
// height from a zero-padded copy of their rows and only `rows` are stored. TransC: the
// product computed is Cᵀ, and c, ldc describe the row-major C it is stored into; its
// column edge is computed at full width too (from zero-padded B slivers).
template <int MR, int NVMax, bool TransC, int RowsMin>
void gemm_serial(Trans ta, Trans tb, int m, int n, int k, float alpha, const float* a, Index lda,
                 const float* b, Index ldb, float beta, float* c, Index ldc) {
  constexpr int NR = NVMax * lanes;
  constexpr int mc_block = std::max(MR, mc_max / MR * MR);
  // Equal k blocks (k = 400 -> 2×200, not 256 + 144).
  const int k_blocks = (k + kc_max - 1) / kc_max;
  const int kc_block = (k + k_blocks - 1) / k_blocks;
  const int nc_block = std::min(n, nc_max);
  const int b_slivers = (nc_block + NR - 1) / NR;
  const std::size_t b_size = std::size_t(b_slivers) * NR * kc_block;
  const std::size_t a_size =
      ta == Trans::Yes ? std::size_t((std::min(m, mc_block) + MR - 1) / MR) * MR * kc_block
                       : (RowsMin > 1 ? std::size_t(MR) * kc_block : 0);
  assert(b_size + a_size <= workspace_floats);
  float* const b_pack = thread_workspace().get(b_size + a_size);
  float* const a_pack = b_pack + b_size;
  constexpr int NVMin = TransC ? NVMax : 1;
  const auto& packed_kernels = kernels<MR, RowsMin, NVMin, NVMax, true, TransC>;
  const auto& direct_kernels = kernels<MR, RowsMin, NVMin, NVMax, false, TransC>;

  for (int p0 = 0; p0 < k; p0 += kc_block) {
    const int kc = std::min(kc_block, k - p0);
    const float beta_block = p0 == 0 ? beta : 1.0f;  // later k blocks accumulate
    for (int j0 = 0; j0 < n; j0 += nc_block) {
      const int nc = std::min(nc_block, n - j0);
      pack_b<NR, TransC>(tb, b, ldb, p0, kc, j0, nc, b_pack);
      for (int i0 = 0; i0 < m; i0 += mc_block) {
        const int mc = std::min(mc_block, m - i0);
        if (ta == Trans::Yes) pack_a_transposed<MR>(a, lda, p0, kc, i0, mc, a_pack);
        for (int s = 0; s * NR < nc; ++s) {
          const int width = std::min(NR, nc - s * NR);
          const int vectors = (width + lanes - 1) / lanes;
          const __mmask16 last_mask = lane_mask(width - (vectors - 1) * lanes);
          const float* b_sliver = b_pack + Index(s) * kc * NR;
          const Index col = Index(j0) + Index(s) * NR;
          for (int r = 0; r * MR < mc; ++r) {
            const int rows = std::min(MR, mc - r * MR);
            const Index row = Index(i0) + Index(r) * MR;
            float* c_tile = TransC ? c + col * ldc + row : c + row * ldc + col;
            const int variant =
                (std::max(rows, RowsMin) - RowsMin) * (NVMax - NVMin + 1) + (std::max(vectors, NVMin) - NVMin);
            const int limit = TransC ? width : rows;
            if (ta == Trans::Yes) {
              packed_kernels[variant](kc, a_pack + Index(r) * kc * MR, lda, b_sliver, c_tile, ldc, alpha, beta_block,
                                      last_mask, limit);
            } else if (rows < RowsMin) {
              pack_a_rows<MR>(a + row * lda + p0, lda, kc, rows, a_pack);
              packed_kernels[variant](kc, a_pack, lda, b_sliver, c_tile, ldc, alpha, beta_block, last_mask, limit);
            } else {
              direct_kernels[variant](kc, a + row * lda + p0, lda, b_sliver, c_tile, ldc, alpha, beta_block,
                                      last_mask, limit);
            }
          }
        }
      }
    }
  }
}

// ---- Products with few rows (m ≤ 4: batch-1 inference) --------------------------------
// With a handful of rows every element of B is used at most 4 times, so packing B (for
// x·Wᵀ: transposing it) costs as much as the product itself. These kernels read B in place.

// lane l of the result = the sum of v[l]'s lanes (a transpose folded into the adds:
// 15 adds and 30 shuffles for 16 dot products).
// (Inlined, with fresh locals at each level, so that the accumulators stay in registers.)
#if defined(__GNUC__)
__attribute__((always_inline))
#endif
inline __m512 reduce16(const __m512 (&v)[16]) noexcept {
  constexpr __mmask16 all = 0xFFFF;
  __m512 s[8], w[4], z[2];
#pragma GCC unroll 16
  for (int t = 0; t < 8; ++t) {  // lanes 0, 2 of each 128-bit lane: v[2t]; 1, 3: v[2t+1]
    s[t] = _mm512_add_ps(_mm512_maskz_unpacklo_ps(all, v[2 * t], v[2 * t + 1]),
                         _mm512_maskz_unpackhi_ps(all, v[2 * t], v[2 * t + 1]));
  }
#pragma GCC unroll 16
  for (int u = 0; u < 4; ++u) {  // lane q of each 128-bit lane: v[4u+q]
    w[u] = _mm512_add_ps(_mm512_maskz_shuffle_ps(all, s[2 * u], s[2 * u + 1], 0x44),
                         _mm512_maskz_shuffle_ps(all, s[2 * u], s[2 * u + 1], 0xEE));
  }
#pragma GCC unroll 16
  for (int q = 0; q < 2; ++q) {
    z[q] = _mm512_add_ps(_mm512_maskz_shuffle_f32x4(all, w[2 * q], w[2 * q + 1], 0x88),
                         _mm512_maskz_shuffle_f32x4(all, w[2 * q], w[2 * q + 1], 0xDD));
  }
  return _mm512_add_ps(_mm512_maskz_shuffle_f32x4(all, z[0], z[1], 0x88),
                       _mm512_maskz_shuffle_f32x4(all, z[0], z[1], 0xDD));
}

// Stores lanes [i·R, i·R + count) of `sums` (already times alpha) as C[i, 0:count] for i < M,
// adding beta·C unless beta == 0.
template <int M, int R>
void store_rows(__m512 sums, int count, float* c, Index ldc, float beta) noexcept {
  const __mmask16 mask = lane_mask(count);
  const __m512i iota = _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
#pragma GCC unroll 16
  for (int i = 0; i < M; ++i) {
    __m512 row = i == 0 ? sums : _mm512_permutexvar_ps(_mm512_add_epi32(iota, _mm512_set1_epi32(i * R)), sums);
    float* out = c + i * ldc;
    if (beta != 0.0f) row = _mm512_fmadd_ps(_mm512_set1_ps(beta), _mm512_maskz_loadu_ps(mask, out), row);
    _mm512_mask_storeu_ps(out, mask, row);
  }
}

// op(B) = Wᵀ (W stored n×k, rows contiguous): C[0:M, 0:rows] = alpha·A·W[0:rows]ᵀ + beta·C
// as M·R ≤ 16 dot products along k, for R - 4 < rows ≤ R (the rows past `rows`, all in the
// last group of 4, repeat the last row and are not stored). A is row-major (row stride lda).
template <int M, int R>
void dot_kernel(int k, const float* a, Index lda, const float* w, Index ldw, int rows, float* c, Index ldc,
                float alpha, float beta) noexcept {
  static_assert(M * R <= 16 && R % 4 == 0);
  // Rows in groups of 4 from one pointer each (w_group + {0,1,2,3}·ldw address directly).
  constexpr int groups = (R + 3) / 4;
  const float* w_group[groups];
  Index offset[4];
  Index last_offset[4];  // the last group's, clamped to its last valid row
#pragma GCC unroll 16
  for (int g = 0; g < groups; ++g) w_group[g] = w + 4 * g * ldw;
#pragma GCC unroll 16
  for (int r = 0; r < 4; ++r) {
    offset[r] = r * ldw;
    last_offset[r] = std::min(r, rows - 4 * (groups - 1) - 1) * ldw;
  }
  __m512 acc[16];
#pragma GCC unroll 16
  for (int l = 0; l < 16; ++l) acc[l] = _mm512_setzero_ps();
  for (int p = 0; p < k; p += lanes) {
    const __mmask16 mask = lane_mask(k - p);
    __m512 av[M];
#pragma GCC unroll 16
    for (int i = 0; i < M; ++i) av[i] = _mm512_maskz_loadu_ps(mask, a + i * lda + p);
#pragma GCC unroll 16
    for (int r = 0; r < R; ++r) {
      const int g = r / 4;
      const Index at = (g == groups - 1 ? last_offset[r % 4] : offset[r % 4]) + p;
      const __m512 wv = _mm512_maskz_loadu_ps(mask, w_group[g] + at);
#pragma GCC unroll 4
      for (int i = 0; i < M; ++i) acc[i * R + r] = _mm512_fmadd_ps(av[i], wv, acc[i * R + r]);
    }
  }
  store_rows<M, R>(_mm512_mul_ps(reduce16(acc), _mm512_set1_ps(alpha)), rows, c, ldc, beta);
}

// op(B) = B (k×n, rows contiguous): C[0:M, 0:cols] = alpha·op(A)·B[:, 0:cols] + beta·C with
// cols ≤ NV·16, one broadcast element of op(A) times NV vectors of a row of B per step.
// op(A)(i, p) is a[i·lda + p], or with ATransposed (A stored k×m) a[p·lda + i].
template <int M, int NV, bool ATransposed = false>
void axpy_kernel(int k, const float* a, Index lda, const float* b, Index ldb, int cols, float* c, Index ldc,
                 float alpha, float beta) noexcept {
  __mmask16 mask[NV];
#pragma GCC unroll 16
  for (int v = 0; v < NV; ++v) mask[v] = lane_mask(cols - v * lanes);
  __m512 acc[M][NV];
#pragma GCC unroll 16
  for (int i = 0; i < M; ++i) {
#pragma GCC unroll 16
    for (int v = 0; v < NV; ++v) acc[i][v] = _mm512_setzero_ps();
  }
  for (int p = 0; p < k; ++p) {
    __m512 bv[NV];
#pragma GCC unroll 16
    for (int v = 0; v < NV; ++v) bv[v] = _mm512_maskz_loadu_ps(mask[v], b + p * ldb + v * lanes);
#pragma GCC unroll 16
    for (int i = 0; i < M; ++i) {
      const __m512 av = _mm512_set1_ps(ATransposed ? a[p * lda + i] : a[i * lda + p]);
#pragma GCC unroll 16
      for (int v = 0; v < NV; ++v) acc[i][v] = _mm512_fmadd_ps(av, bv[v], acc[i][v]);
    }
  }
  const __m512 alpha_v = _mm512_set1_ps(alpha), beta_v = _mm512_set1_ps(beta);
#pragma GCC unroll 16
  for (int i = 0; i < M; ++i) {
#pragma GCC unroll 16
    for (int v = 0; v < NV; ++v) {
      float* out = c + i * ldc + v * lanes;
      __m512 result = _mm512_mul_ps(acc[i][v], alpha_v);
      if (beta != 0.0f) result = _mm512_fmadd_ps(beta_v, _mm512_maskz_loadu_ps(mask[v], out), result);
      _mm512_mask_storeu_ps(out, mask[v], result);
    }
  }
}

// M rows of C (M ≤ 4) from a row-major op(A) (row stride lda).
template <int M>
void few_rows(Trans tb, int n, int k, float alpha, const float* a, Index lda, const float* b, Index ldb, float beta,
              float* c, Index ldc) noexcept {
  if (tb == Trans::Yes) {
    // 16 dot products per kernel call (12 for 3 rows of A): 16 rows of W for one row of A, ...
    constexpr int R = M == 1 ? 16 : M == 2 ? 8 : 4;
    int j = 0;
    for (; j + R <= n; j += R) dot_kernel<M, R>(k, a, lda, b + j * ldb, ldb, R, c + j, ldc, alpha, beta);
    const int rest = n - j;
    const float* w = b + j * ldb;
    // The edge in as few rows as the next multiple of 4 (a 9-row output layer: 12).
    if (rest == 0) return;
    if (rest <= 4) return dot_kernel<M, 4>(k, a, lda, w, ldb, rest, c + j, ldc, alpha, beta);
    if constexpr (M == 1) {
      if (rest <= 8) return dot_kernel<1, 8>(k, a, lda, w, ldb, rest, c + j, ldc, alpha, beta);
      if (rest <= 12) return dot_kernel<1, 12>(k, a, lda, w, ldb, rest, c + j, ldc, alpha, beta);
    }
    if (rest > 4) dot_kernel<M, R>(k, a, lda, w, ldb, rest, c + j, ldc, alpha, beta);
  } else {
    // 128 columns per pass for one row of A (8 accumulators), 64 for more.
    constexpr int NV = M == 1 ? 8 : 4;
    int j = 0;
    for (; j + NV * lanes <= n; j += NV * lanes)
      axpy_kernel<M, NV>(k, a, lda, b + j, ldb, NV * lanes, c + j, ldc, alpha, beta);
    const int rest = n - j;
    if (rest == 0) return;
    if (rest <= lanes) return axpy_kernel<M, 1>(k, a, lda, b + j, ldb, rest, c + j, ldc, alpha, beta);
    if (rest <= 2 * lanes) return axpy_kernel<M, 2>(k, a, lda, b + j, ldb, rest, c + j, ldc, alpha, beta);
    if (NV == 8 && rest <= 4 * lanes) return axpy_kernel<M, 4>(k, a, lda, b + j, ldb, rest, c + j, ldc, alpha, beta);
    axpy_kernel<M, NV>(k, a, lda, b + j, ldb, rest, c + j, ldc, alpha, beta);
  }
}

// m ≤ 4 rows; a transposed A (k×m) is first copied row-major into `scratch` (m·k floats).
inline void gemm_few_rows(Trans ta, Trans tb, int m, int n, int k, float alpha, const float* a, Index lda,
                          const float* b, Index ldb, float beta, float* c, Index ldc, float* scratch) noexcept {
  if (ta == Trans::Yes) {
    for (int p = 0; p < k; ++p) {
      for (int i = 0; i < m; ++i) scratch[Index(i) * k + p] = a[p * lda + i];
    }
    a = scratch;
    lda = k;
  }
  switch (m) {
    case 1: return few_rows<1>(tb, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
    case 2: return few_rows<2>(tb, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
    case 3: return few_rows<3>(tb, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
    default: return few_rows<4>(tb, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  }
}

// Products with m ≤ 4 rows, or n ≤ 4 columns (as Cᵀ = op(B)ᵀ·op(A)ᵀ, computed into the
// workspace and transposed into C: a 4-wide input layer's weight gradient then reads dy in
// place instead of packing it). False when the workspace is too small for the copies.
inline bool gemm_few_rows_or_columns(Trans ta, Trans tb, int m, int n, int k, float alpha, const float* a,
                                     Index lda, const float* b, Index ldb, float beta, float* c, Index ldc) {
  if (m <= 4) {
    const std::size_t scratch = ta == Trans::Yes ? std::size_t(m) * k : 0;
    if (scratch > workspace_floats) return false;
    gemm_few_rows(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc, thread_workspace().get(scratch));
    return true;
  }
  if (n > 4) return false;
  // Cᵀ[n×m] = op(B)ᵀ·op(A)ᵀ: op(B)ᵀ is transposed (needs the copy) when B is not.
  const std::size_t copy = tb == Trans::No ? std::size_t(n) * k : 0, result = std::size_t(n) * m;
  if (copy + result > workspace_floats) return false;
  float* const scratch = thread_workspace().get(copy + result);
  float* const ct = scratch + copy;
  gemm_few_rows(tb == Trans::No ? Trans::Yes : Trans::No, ta == Trans::No ? Trans::Yes : Trans::No, n, m, k, alpha,
                b, ldb, a, lda, 0.0f, ct, m, scratch);
  for (Index i = 0; i < m; ++i) {
    float* row = c + i * ldc;
    for (int j = 0; j < n; ++j) row[j] = (beta == 0.0f ? 0.0f : beta * row[j]) + ct[Index(j) * m + i];
  }
  return true;
}

// ---- Narrow products (d_model 8–32 layers) --------------------------------------------
// A layer of 8–32 features makes products with few outputs and inputs (x·Wᵀ, the input
// gradient) and weight gradients dYᵀ·X with a few-row, few-column result summed over all
// tokens. Packing (a copy of X or dY as large as the product's input) and the 6×64 tile's
// unused columns then cost several times the arithmetic (5–18 flops per cycle measured), so
// these read B's rows in place and broadcast op(A) into 8-row × (1 or 2)-vector register
// tiles (axpy_kernel).

using AxpyKernel = void (*)(int, const float*, Index, const float*, Index, int, float*, Index, float, float) noexcept;
// axpy_kernel<rows, NV, ATransposed> for rows 1..8, at index rows − 1.
template <int NV, bool ATransposed, std::size_t... Row>
constexpr std::array<AxpyKernel, sizeof...(Row)> axpy_kernels(std::index_sequence<Row...>) {
  return {axpy_kernel<int(Row) + 1, NV, ATransposed>...};
}

// C = alpha·op(A)·B + beta·C, B (k×n) read in place: rows of C in blocks of 8, columns in
// blocks of 16 (op(A) = A: n ≤ 16) or 32 (op(A) = Aᵀ).
template <bool ATransposed>
void broadcast_product(int m, int n, int k, float alpha, const float* a, Index lda, const float* b, Index ldb,
                       float beta, float* c, Index ldc) noexcept {
  constexpr int max_vectors = ATransposed ? 2 : 1;
  static constexpr auto one = axpy_kernels<1, ATransposed>(std::make_index_sequence<8>{});
  static constexpr auto two = axpy_kernels<max_vectors, ATransposed>(std::make_index_sequence<8>{});
  for (int j = 0; j < n; j += max_vectors * lanes) {
    const int cols = std::min(max_vectors * lanes, n - j);
    const auto& kernels = cols <= lanes ? one : two;
    for (int i = 0; i < m; i += 8) {
      const int rows = std::min(8, m - i);
      const float* a_rows = ATransposed ? a + i : a + Index(i) * lda;
      kernels[std::size_t(rows - 1)](k, a_rows, lda, b + j, ldb, cols, c + Index(i) * ldc + j, ldc, alpha, beta);
    }
  }
}

// C = alpha·A·op(B) + beta·C with at most 8 outputs (n ≤ 8, op(A) = A), two rows of C per
// vector: row i in the low 8 lanes, row i + 1 in the high 8, so no lane idles (a broadcast tile
// leaves half of each vector empty at 8 outputs). Per block of 8 inputs p0.., a pair of rows is
// loaded as four 128-bit lanes [a_i(p0..+3) | a_i(p0+4..+7) | a_j(p0..+3) | a_j(p0+4..+7)];
// broadcasting element q inside each lane (vpermilps) pairs lane 0 with input p0 + q and lane 1
// with p0 + 4 + q, and the lane-swapped pair gives the other two, so the weights are laid out
// to match: direct[q] holds op(B) rows p0 + q (outputs 0..3) and p0 + 4 + q (outputs 4..7),
// swapped[q] the reverse. In a standalone test of the tile schemes (an 832 × 8 × 8 product in
// cache) this ran 1.4× faster than the same pairing with cross-lane broadcasts (vpermps) and
// 2.3× faster than the broadcast tile; inside the training steps see docs/results.md.
namespace paired {

inline constexpr int vectors_per_block = 8;  // direct[0..3], swapped[0..3]

// The weights of every block of 8 inputs, laid out as above (zero past k and past n).
inline void lay_out_weights(Trans tb, int n, int k, const float* b, Index ldb, float* w) noexcept {
  auto weight = [&](int p, int j) {
    if (p >= k || j >= n) return 0.0f;
    return tb == Trans::Yes ? b[Index(j) * ldb + p] : b[Index(p) * ldb + j];
  };
  for (int p0 = 0; p0 < k; p0 += 8) {
    float* block = w + Index(p0 / 8) * vectors_per_block * lanes;
    for (int q = 0; q < 4; ++q) {
      float* direct = block + q * lanes;
      float* swapped = block + (4 + q) * lanes;
      for (int half = 0; half < 2; ++half) {
        for (int j = 0; j < 4; ++j) {
          direct[8 * half + j] = weight(p0 + q, j);
          direct[8 * half + 4 + j] = weight(p0 + 4 + q, 4 + j);
          swapped[8 * half + j] = weight(p0 + 4 + q, j);
          swapped[8 * half + 4 + j] = weight(p0 + q, 4 + j);
        }
      }
    }
  }
}

// Inputs p0 + Q and p0 + 4 + Q of a block, for every pair: element Q of each 128-bit lane
// (vpermilps, immediate Q·0b01010101) of the pair and of the lane-swapped pair.
template <int Q, int Pairs>
inline void accumulate_input(__m512 (&acc)[Pairs], const __m512 (&pair)[Pairs], const __m512 (&swapped)[Pairs],
                             const float* block) noexcept {
  const __m512 direct_w = _mm512_loadu_ps(block + Q * lanes);
  const __m512 swapped_w = _mm512_loadu_ps(block + (4 + Q) * lanes);
#pragma GCC unroll 4
  for (int r = 0; r < Pairs; ++r) {
    acc[r] = _mm512_fmadd_ps(_mm512_maskz_permute_ps(0xFFFF, pair[r], Q * 0x55), direct_w, acc[r]);
    acc[r] = _mm512_fmadd_ps(_mm512_maskz_permute_ps(0xFFFF, swapped[r], Q * 0x55), swapped_w, acc[r]);
  }
}

// Rows [0, rows) of C, rows ≤ 2·Pairs.
template <int Pairs>
void tile(int rows, int n, int k, float alpha, const float* a, Index lda, const float* w, float beta, float* c,
          Index ldc) noexcept {
  __m512 acc[Pairs];
#pragma GCC unroll 4
  for (int r = 0; r < Pairs; ++r) acc[r] = _mm512_setzero_ps();
  for (int p0 = 0; p0 < k; p0 += 8) {
    const __mmask8 in = __mmask8(lane_mask(std::min(8, k - p0)));
    const float* block = w + Index(p0 / 8) * vectors_per_block * lanes;
    __m512 pair[Pairs], swapped[Pairs];
#pragma GCC unroll 4
    for (int r = 0; r < Pairs; ++r) {
      const __m256 low = _mm256_maskz_loadu_ps(in, a + Index(2 * r) * lda + p0);
      const __m256 high = 2 * r + 1 < rows ? _mm256_maskz_loadu_ps(in, a + Index(2 * r + 1) * lda + p0)
                                           : _mm256_setzero_ps();
      pair[r] = _mm512_insertf32x8(_mm512_castps256_ps512(low), high, 1);
      swapped[r] = _mm512_maskz_shuffle_f32x4(0xFFFF, pair[r], pair[r], 0b10110001);
    }
    accumulate_input<0>(acc, pair, swapped, block);
    accumulate_input<1>(acc, pair, swapped, block);
    accumulate_input<2>(acc, pair, swapped, block);
    accumulate_input<3>(acc, pair, swapped, block);
  }
  const __mmask8 out = __mmask8(lane_mask(n));
  const __m256 alpha_v = _mm256_set1_ps(alpha), beta_v = _mm256_set1_ps(beta);
#pragma GCC unroll 4
  for (int r = 0; r < Pairs; ++r) {
    for (int half = 0; half < 2 && 2 * r + half < rows; ++half) {
      float* row = c + Index(2 * r + half) * ldc;
      const __m256 sum = half == 0 ? low_half(acc[r]) : high_half(acc[r]);
      __m256 result = _mm256_mul_ps(sum, alpha_v);
      if (beta != 0.0f) result = _mm256_fmadd_ps(beta_v, _mm256_maskz_loadu_ps(out, row), result);
      _mm256_mask_storeu_ps(row, out, result);
    }
  }
}

inline void product(Trans tb, int m, int n, int k, float alpha, const float* a, Index lda, const float* b, Index ldb,
                    float beta, float* c, Index ldc) noexcept {
  float* const w = thread_workspace().get(std::size_t((k + 7) / 8) * vectors_per_block * lanes);
  lay_out_weights(tb, n, k, b, ldb, w);
  int i = 0;
  for (; i + 8 <= m; i += 8) tile<4>(8, n, k, alpha, a + Index(i) * lda, lda, w, beta, c + Index(i) * ldc, ldc);
  const int rest = m - i;
  const float* a_rest = a + Index(i) * lda;
  float* c_rest = c + Index(i) * ldc;
  if (rest > 4) tile<4>(rest, n, k, alpha, a_rest, lda, w, beta, c_rest, ldc);
  else if (rest > 2) tile<2>(rest, n, k, alpha, a_rest, lda, w, beta, c_rest, ldc);
  else if (rest > 0) tile<1>(rest, n, k, alpha, a_rest, lda, w, beta, c_rest, ldc);
}

}  // namespace paired

// Where the broadcast tiles measured faster inside a d_model-8 training step (per-shape
// cycle counts, bench_transformer_policy): x·W with 8–16 outputs (1.4–5×; with 17–32 outputs
// the packed path stayed ahead by 4–35%), and weight gradients of at most 32 × 32 (1.6–3× on
// most shapes, one of them, 24 × 8 over 896 rows, 36% slower in one run; 8 × 300 over 256 rows
// was 1.9× faster alone but 31% slower in the step, so wider ones pack).
inline constexpr int narrow_max_n = lanes;             // op(A) = A
inline constexpr int narrow_max_k = 64;                // op(A) = A: Wᵀ is copied (k·n ≤ 1024 floats)
inline constexpr int narrow_gradient_max = 2 * lanes;  // op(A) = Aᵀ: m, n ≤ this

// The narrow products above; false for other shapes.
inline bool gemm_narrow(Trans ta, Trans tb, int m, int n, int k, float alpha, const float* a, Index lda,
                        const float* b, Index ldb, float beta, float* c, Index ldc) {
  if (ta == Trans::No) {
    if (n > narrow_max_n || k > narrow_max_k || m < 8) return false;
    if (n <= 8) {
      paired::product(tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
      return true;
    }
    if (tb == Trans::Yes) {  // Wᵀ (W stored n×k) copied k×n, rows contiguous
      float* const wt = thread_workspace().get(std::size_t(k) * n);
      for (int j = 0; j < n; ++j)
        for (int p = 0; p < k; ++p) wt[Index(p) * n + j] = b[Index(j) * ldb + p];
      b = wt;
      ldb = n;
    }
    broadcast_product<false>(m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
    return true;
  }
  if (tb == Trans::Yes) return false;
  // op(A) = Aᵀ (A stored k×m), B stored k×n: both read row by row along k.
  if (m > narrow_gradient_max || n > narrow_gradient_max) return false;
  if (n >= m) {
    broadcast_product<true>(m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
    return true;
  }
  // Fewer columns than rows: Cᵀ = Bᵀ·A fills the vectors along m, then is added into C.
  float* const ct = thread_workspace().get(std::size_t(n) * m);
  broadcast_product<true>(n, m, k, alpha, b, ldb, a, lda, 0.0f, ct, m);
  for (Index i = 0; i < m; ++i) {
    float* row = c + i * ldc;
    for (int j = 0; j < n; ++j) row[j] = (beta == 0.0f ? 0.0f : beta * row[j]) + ct[Index(j) * m + i];
  }
  return true;
}

inline void gemm_serial_dispatch(Trans ta, Trans tb, int m, int n, int k, float alpha, const float* a,
                                 Index lda, const float* b, Index ldb, float beta, float* c, Index ldc) {
  if (gemm_few_rows_or_columns(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc)) return;
  if (gemm_narrow(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc)) return;
  // A 6×64 tile keeps 24 accumulators busy when 16 < n (few rows, as in the 9×400 weight
  // gradient of an output layer, still make 6+3-row tiles of 64 columns). A product with
  // few columns is computed as Cᵀ = op(B)ᵀ·op(A)ᵀ (its tile transposed on the way out), so
  // a 256×9 output layer still fills whole vectors with ≥ 16 accumulators; 14–16 columns
  // take a 24×16 tile.
  const Trans flip_a = ta == Trans::No ? Trans::Yes : Trans::No;
  const Trans flip_b = tb == Trans::No ? Trans::Yes : Trans::No;
  // (In the Cᵀ products the n rows are one tile, whose height is exactly n.)
  if (n <= 13 && n < m) {
    if (n <= 5) {
      gemm_serial<5, 4, true, 1>(flip_b, flip_a, n, m, k, alpha, b, ldb, a, lda, beta, c, ldc);
    } else if (n <= 8) {
      gemm_serial<8, 3, true, 6>(flip_b, flip_a, n, m, k, alpha, b, ldb, a, lda, beta, c, ldc);
    } else {
      gemm_serial<13, 2, true, 9>(flip_b, flip_a, n, m, k, alpha, b, ldb, a, lda, beta, c, ldc);
    }
  } else if (n <= lanes) {
    gemm_serial<24, 1, false, 24>(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  } else {
    gemm_serial<6, 4, false, 1>(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  }
}

// A product split into parts along rows (units of 6) or columns (units of 16).
struct ParallelProduct {
  Trans ta, tb;
  int m, n, k;
  float alpha;
  const float* a;
  Index lda;
  const float* b;
  Index ldb;
  float beta;
  float* c;
  Index ldc;
  bool split_columns;
  int units;
  int unit;

  static void run_part(void* context, int part, int parts) noexcept {
    const auto& g = *static_cast<const ParallelProduct*>(context);
    const int first = g.units * part / parts * g.unit;
    const int total = g.split_columns ? g.n : g.m;
    const int last = std::min(total, g.units * (part + 1) / parts * g.unit);
    if (first >= last) return;
    if (g.split_columns) {
      const float* b = g.tb == Trans::No ? g.b + first : g.b + Index(first) * g.ldb;
      gemm_serial_dispatch(g.ta, g.tb, g.m, last - first, g.k, g.alpha, g.a, g.lda, b, g.ldb, g.beta,
                           g.c + first, g.ldc);
    } else {
      const float* a = g.ta == Trans::No ? g.a + Index(first) * g.lda : g.a + first;
      gemm_serial_dispatch(g.ta, g.tb, last - first, g.n, g.k, g.alpha, a, g.lda, g.b, g.ldb, g.beta,
                           g.c + Index(first) * g.ldc, g.ldc);
    }
  }
};

// Below this many flops (~50 µs on one core) the split does not pay inside a training
// step: the 0.8–2 MFLOP products of a narrow layer ran 1.3–1.7× faster on two threads when
// repeated alone, but 1.1–3× slower between the big products of an MLP step, where their
// operands were last written on the other core and each cache line crossed between cores.
constexpr double parallel_min_flops = 8.0e6;

inline void gemm(Trans ta, Trans tb, int m, int n, int k, float alpha, const float* a, Index lda,
                 const float* b, Index ldb, float beta, float* c, Index ldc) {
  auto& pool = ThreadPool::instance();
  const int threads = pool.size();
  if (threads > 1 && 2.0 * m * n * k >= parallel_min_flops) {
    // Split the columns when each thread gets at least two 16-wide units: each thread then
    // packs (for x·Wᵀ: transposes) only its own half of B, which measured 5–20% faster
    // than splitting rows. Narrow products (n ≤ 16 or so) split their rows.
    const int col_units = (n + lanes - 1) / lanes;
    const int row_units = (m + 5) / 6;
    const int parts_c = std::min(threads, col_units);
    const int parts_r = std::min(threads, row_units);
    const bool split_columns = col_units >= 2 * threads || parts_c >= parts_r;
    const int parts = split_columns ? parts_c : parts_r;
    if (parts > 1) {
      ParallelProduct product{ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc,
                              split_columns, split_columns ? col_units : row_units,
                              split_columns ? lanes : 6};
      if (pool.try_run(&ParallelProduct::run_part, &product, parts)) return;
    }
  }
  gemm_serial_dispatch(ta, tb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

}  // namespace avx512
#endif  // __AVX512F__

}  // namespace detail

// C[m×n] = alpha · op(A)[m×k] · op(B)[k×n] + beta · C on row-major matrices with row strides
// lda, ldb, ldc. op(A) = A (m×k stored, lda ≥ k) or Aᵀ (k×m stored, lda ≥ m); likewise B.
// beta == 0 overwrites C (even NaN); k == 0 or alpha == 0 gives C = beta·C.
template <class S>
void gemm(Trans trans_a, Trans trans_b, int m, int n, int k, S alpha, const S* a, int lda, const S* b,
          int ldb, S beta, S* c, int ldc) {
  assert(m >= 0 && n >= 0 && k >= 0);
  assert(lda >= std::max(1, trans_a == Trans::No ? k : m));
  assert(ldb >= std::max(1, trans_b == Trans::No ? n : k));
  assert(ldc >= std::max(1, n));
  if (m == 0 || n == 0) return;
  if (k == 0 || alpha == S(0)) {
    detail::scale_matrix(m, n, beta, c, ldc);
    return;
  }
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<S, float>) {
    detail::avx512::gemm(trans_a, trans_b, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
    return;
  }
#endif
  detail::gemm_reference<S>(trans_a, trans_b, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

}  // namespace gcrl::nn
