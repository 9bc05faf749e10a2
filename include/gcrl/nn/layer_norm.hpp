// Layer normalisation over the D features of every row (Ba, Kiros & Hinton 2016):
//   y = (x − mean) / sqrt(var + eps) ⊙ weight + bias,   var the biased variance,
// with eps 1e-5 and the tensors named "<name>.weight", "<name>.bias" as nn.LayerNorm(D)
// names them, so PyTorch weights load unchanged. As in llm.c, the forward keeps only each
// row's mean and 1/σ; the backward recomputes x̂ from x.
#pragma once

#include <cassert>
#include <cmath>
#include <string>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"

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
};

}  // namespace gcrl::nn
