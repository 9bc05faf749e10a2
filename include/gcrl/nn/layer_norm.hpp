// Layer normalisation over the D features of every row (Ba, Kiros & Hinton 2016):
//   y = (x − mean) / sqrt(var + eps) ⊙ weight + bias,   var the biased variance,
// with eps 1e-5 and the tensors named "<name>.weight", "<name>.bias" as nn.LayerNorm(D)
// names them, so PyTorch weights load unchanged. As in llm.c, the forward keeps only each
// row's mean and 1/σ; the backward recomputes x̂ from x. Over 8 features in float (the
// report's d_model-8 models) 16 rows go at once, transposed so that each feature is one vector
// and every per-row sum is a vertical add: a row's 8 values are too few to fill a vector.
#pragma once

#include <cassert>
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <string>
#include <type_traits>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/gemm.hpp"

namespace gcrl::nn {

template <class S, int D>
class LayerNorm {
 public:
  static constexpr int features = D;
  static constexpr double eps = 1e-5;
  static constexpr std::size_t arena_size = 2 * ParameterArena<S>::footprint(D);

  using Vector = Eigen::Map<RowVec<S, D>, Eigen::Aligned64>;

  // Per-row statistics of the last forward, sized on first use and reused.
  struct Workspace {
    Eigen::Matrix<S, Eigen::Dynamic, 1> mean;
    Eigen::Matrix<S, Eigen::Dynamic, 1> rstd;  // 1 / sqrt(var + eps)
  };

  LayerNorm(ParameterArena<S>& arena, const std::string& name)
      : LayerNorm{arena.take(name + ".weight", {D}), arena.take(name + ".bias", {D})} {}

  // PyTorch's default: weight 1, bias 0.
  void init_default() {
    weight.setOnes();
    bias.setZero();
  }
  void init_default(Rng&) { init_default(); }

  // x: B × D  →  y: B × D (y must not alias x: the backward needs x)
  void forward(const Rows<S, D>& x, Rows<S, D>& y, Workspace& ws) const {
    assert(&x != &y);
    const auto rows = x.rows();
    y.resize(rows, D);
    ws.mean.resize(rows);
    ws.rstd.resize(rows);
#if defined(__AVX512F__)
    if constexpr (rows_of_8) {
      forward_rows_of_8(x, y, ws);
      return;
    }
#endif
    for (Eigen::Index r = 0; r < rows; ++r) {
      const auto row = x.row(r).array();
      const S mean = row.sum() / S(D);
      const S var = (row - mean).square().sum() / S(D);
      const S rstd = S(1) / std::sqrt(var + S(eps));
      ws.mean[r] = mean;
      ws.rstd[r] = rstd;
      y.row(r).array() = (row - mean) * rstd * weight.array() + bias.array();
    }
  }

  // x: B × D, dy: B × D  →  dx: B × D (skipped when null; may alias dy);
  // weight_grad += Σ dy ⊙ x̂, bias_grad += Σ dy.
  // dx = rstd · (dx̂ − mean(dx̂) − x̂ · mean(dx̂ ⊙ x̂)),  dx̂ = dy ⊙ weight.
  void backward(const Rows<S, D>& x, const Rows<S, D>& dy, const Workspace& ws, Rows<S, D>* dx) {
    const auto rows = x.rows();
    assert(dy.rows() == rows && ws.mean.size() == rows);
    if (dx && dx != &dy) dx->resize(rows, D);
#if defined(__AVX512F__)
    if constexpr (rows_of_8) {
      backward_rows_of_8(x, dy, ws, dx);
      return;
    }
#endif
    for (Eigen::Index r = 0; r < rows; ++r) {
      const RowVec<S, D> xhat = (x.row(r).array() - ws.mean[r]) * ws.rstd[r];
      const RowVec<S, D> upstream = dy.row(r);
      weight_grad.array() += upstream.array() * xhat.array();
      bias_grad += upstream;
      if (dx) {
        const RowVec<S, D> dxhat = upstream.array() * weight.array();
        const S mean_dxhat = dxhat.sum() / S(D);
        const S mean_dxhat_xhat = (dxhat.array() * xhat.array()).sum() / S(D);
        dx->row(r).array() = (dxhat.array() - mean_dxhat - xhat.array() * mean_dxhat_xhat) * ws.rstd[r];
      }
    }
  }

  Vector weight;
  Vector weight_grad;
  Vector bias;
  Vector bias_grad;

 private:
  LayerNorm(typename ParameterArena<S>::Slice w, typename ParameterArena<S>::Slice b)
      : weight(w.value), weight_grad(w.grad), bias(b.value), bias_grad(b.grad) {}

  static constexpr bool rows_of_8 = std::is_same_v<S, float> && D == 8;

#if defined(__AVX512F__)
  // 16 rows at a time: after the transpose v[c] holds feature c of the 16 rows, so a row's
  // sums are vertical adds and its 1/σ one vector division. The operations are the scalar
  // path's, in its order, but for the order of the sums over a row's 8 features.
  void forward_rows_of_8(const Rows<S, D>& x, Rows<S, D>& y, Workspace& ws) const {
    using detail::avx512::lane_mask, detail::avx512::load_rows_of_8, detail::avx512::store_rows_of_8,
        detail::avx512::transpose8x8_halves;
    const auto rows = int(x.rows());
    const __m512 eighth = _mm512_set1_ps(1.0f / 8), epsilon = _mm512_set1_ps(float(eps)), one = _mm512_set1_ps(1.0f);
    for (int r0 = 0; r0 < rows; r0 += 16) {
      const int height = std::min(16, rows - r0);
      __m512 v[8];
      load_rows_of_8(x.data() + std::ptrdiff_t(r0) * D, D, height, D, v);
      transpose8x8_halves(v);
      __m512 sum = v[0];
      for (int c = 1; c < 8; ++c) sum = _mm512_add_ps(sum, v[c]);
      const __m512 mean = _mm512_mul_ps(sum, eighth);
      __m512 squares = _mm512_setzero_ps();
      for (int c = 0; c < 8; ++c) {
        v[c] = _mm512_sub_ps(v[c], mean);
        squares = _mm512_fmadd_ps(v[c], v[c], squares);
      }
      const __m512 rstd = _mm512_div_ps(one, _mm512_sqrt_ps(_mm512_add_ps(_mm512_mul_ps(squares, eighth), epsilon)));
      for (int c = 0; c < 8; ++c)
        v[c] = _mm512_fmadd_ps(_mm512_mul_ps(v[c], rstd), _mm512_set1_ps(weight[c]), _mm512_set1_ps(bias[c]));
      const __mmask16 valid = lane_mask(height);
      _mm512_mask_storeu_ps(ws.mean.data() + r0, valid, mean);
      _mm512_mask_storeu_ps(ws.rstd.data() + r0, valid, rstd);
      transpose8x8_halves(v);
      store_rows_of_8(v, height, y.data() + std::ptrdiff_t(r0) * D, D);
    }
  }

  // dx may alias dy: each block of 16 rows is read whole before it is written.
  void backward_rows_of_8(const Rows<S, D>& x, const Rows<S, D>& dy, const Workspace& ws, Rows<S, D>* dx) {
    using detail::avx512::lane_mask, detail::avx512::load_rows_of_8, detail::avx512::store_rows_of_8,
        detail::avx512::transpose8x8_halves;
    const auto rows = int(x.rows());
    const __m512 eighth = _mm512_set1_ps(1.0f / 8);
    __m512 weight_sums[8], bias_sums[8];  // lane i: the rows ≡ i (mod 16), summed at the end
    for (int c = 0; c < 8; ++c) weight_sums[c] = bias_sums[c] = _mm512_setzero_ps();
    for (int r0 = 0; r0 < rows; r0 += 16) {
      const int height = std::min(16, rows - r0);
      const __mmask16 valid = lane_mask(height);
      const __m512 mean = _mm512_maskz_loadu_ps(valid, ws.mean.data() + r0);
      const __m512 rstd = _mm512_maskz_loadu_ps(valid, ws.rstd.data() + r0);
      __m512 xhat[8], upstream[8];
      load_rows_of_8(x.data() + std::ptrdiff_t(r0) * D, D, height, D, xhat);
      load_rows_of_8(dy.data() + std::ptrdiff_t(r0) * D, D, height, D, upstream);
      transpose8x8_halves(xhat);
      transpose8x8_halves(upstream);
      __m512 mean_dxhat = _mm512_setzero_ps(), mean_dxhat_xhat = _mm512_setzero_ps();
      for (int c = 0; c < 8; ++c) {
        xhat[c] = _mm512_mul_ps(_mm512_sub_ps(xhat[c], mean), rstd);
        weight_sums[c] = _mm512_fmadd_ps(upstream[c], xhat[c], weight_sums[c]);
        bias_sums[c] = _mm512_add_ps(bias_sums[c], upstream[c]);
        upstream[c] = _mm512_mul_ps(upstream[c], _mm512_set1_ps(weight[c]));  // now dx̂
        mean_dxhat = _mm512_add_ps(mean_dxhat, upstream[c]);
        mean_dxhat_xhat = _mm512_fmadd_ps(upstream[c], xhat[c], mean_dxhat_xhat);
      }
      if (!dx) continue;
      mean_dxhat = _mm512_mul_ps(mean_dxhat, eighth);
      mean_dxhat_xhat = _mm512_mul_ps(mean_dxhat_xhat, eighth);
      for (int c = 0; c < 8; ++c)
        upstream[c] = _mm512_mul_ps(_mm512_sub_ps(_mm512_sub_ps(upstream[c], mean_dxhat), _mm512_mul_ps(xhat[c], mean_dxhat_xhat)), rstd);
      transpose8x8_halves(upstream);
      store_rows_of_8(upstream, height, dx->data() + std::ptrdiff_t(r0) * D, D);
    }
    for (int c = 0; c < 8; ++c) {
      weight_grad[c] += detail::avx512::sum16(weight_sums[c]);
      bias_grad[c] += detail::avx512::sum16(bias_sums[c]);
    }
  }
#endif
};

}  // namespace gcrl::nn
