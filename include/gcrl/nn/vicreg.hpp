// VICReg's variance and covariance terms (Bardes, Ponce & LeCun 2022; the report's eqs. 29–31)
// in the single-view form the report's code uses (gcsl/algo/gcsl.py calls variance_loss(s) and
// covariance_loss(s) of one batch; no invariance term, the cross-entropy plays that role;
// formulas as in reference/gcsl_and_report_code.md §2.5):
//   variance(Z)   = (1/D) Σ_j relu(γ − sqrt(Var_j(Z) + ε))     γ = 1, ε = 1e-4, Var unbiased (N − 1)
//   covariance(Z) = (1/D) Σ_{i≠j} C_ij²,   C = Z̃ᵀZ̃ / (N − 1),   Z̃ = Z − mean over the batch
// with their exact gradients w.r.t. Z (N × D, one row per sample, N ≥ 2):
//   ∂variance/∂z_nj   = −[s_j < γ] · z̃_nj / (D (N − 1) s_j),   s_j = sqrt(Var_j + ε)
//   ∂covariance/∂Z    = 4 / (D (N − 1)) · Z̃ · offdiag(C)       (the centring adds nothing: Σ_n z̃_n = 0)
// The report's total loss is λ·CE + μ·variance + ν·covariance with λ = μ = 10, ν = 1.
//
// The expander the terms act on (transformer path) is the report's nn.Sequential
// Linear(d→128) → ReLU → Linear(128→128) → ReLU → Linear(128→64): no BatchNorm (unlike the
// VICReg paper's expander), so it is a plain Mlp; constructed with the prefix "expander" its
// tensors are "expander.{0,2,4}.{weight,bias}" as in the report's state_dict.
#pragma once

#include <cassert>
#include <cmath>
#include <string>

#include "gcrl/core/error.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/nn/mlp.hpp"

namespace gcrl::nn {

template <class S, int DModel>
using VicRegExpander = Mlp<S, ReLU, DModel, 128, 128, 64>;

struct VicRegConfig {
  double variance_weight = 10.0;   // μ
  double covariance_weight = 1.0;  // ν
  double hinge = 1.0;              // γ: the standard deviation below which the variance term acts
  double epsilon = 1e-4;           // ε inside the square root
};

// Sized on the first call, reused for every batch of the same size.
template <class S, int D>
struct VicRegWorkspace {
  Rows<S, D> centred;     // N × D: Z − mean over the batch
  Rows<S, D> covariance;  // D × D: C (its diagonal zeroed once the gradient is taken)
  RowVec<S, D> mean;
  RowVec<S, D> gradient_scale;  // per column: ∂variance/∂z̃_nj = scale_j · z̃_nj
};

namespace detail {
template <class S, int D>
void vicreg_centre(const Rows<S, D>& z, VicRegWorkspace<S, D>& ws) {
  if (z.rows() < 2)
    throw Error("VICReg needs a batch of at least 2 rows (its variance is unbiased), got " +
                std::to_string(z.rows()));
  ws.mean = z.colwise().sum() / S(z.rows());
  ws.centred.resize(z.rows(), D);
  ws.centred = z.rowwise() - ws.mean;
}

template <class S, int D>
S vicreg_variance_centred(VicRegWorkspace<S, D>& ws, Rows<S, D>* dz, S weight, double hinge, double epsilon) {
  const S inv_n1 = S(1) / S(ws.centred.rows() - 1);
  ws.gradient_scale = (ws.centred.colwise().squaredNorm() * inv_n1).array() + S(epsilon);
  S loss = 0;
  for (int j = 0; j < D; ++j) {
    const S std_dev = std::sqrt(ws.gradient_scale[j]);
    const bool active = std_dev < S(hinge);  // relu'(0) = 0, as in PyTorch
    if (active) loss += S(hinge) - std_dev;
    ws.gradient_scale[j] = active ? -weight * inv_n1 / (S(D) * std_dev) : S(0);
  }
  if (dz) dz->array() += ws.centred.array().rowwise() * ws.gradient_scale.array();
  return loss / S(D);
}

template <class S, int D>
S vicreg_covariance_centred(VicRegWorkspace<S, D>& ws, Rows<S, D>* dz, S weight) {
  const auto n = static_cast<int>(ws.centred.rows());
  const S inv_n1 = S(1) / S(n - 1);
  ws.covariance.resize(D, D);
  gemm<S>(Trans::Yes, Trans::No, D, D, n, inv_n1, ws.centred.data(), D, ws.centred.data(), D, S(0),
          ws.covariance.data(), D);
  const S off_diagonal = ws.covariance.squaredNorm() - ws.covariance.diagonal().squaredNorm();
  if (dz) {
    ws.covariance.diagonal().setZero();
    gemm<S>(Trans::No, Trans::No, n, D, D, weight * S(4) * inv_n1 / S(D), ws.centred.data(), D,
            ws.covariance.data(), D, S(1), dz->data(), D);
  }
  return off_diagonal / S(D);
}
}  // namespace detail

// z: N × D  →  the variance term; when dz (N × D) is given, dz += weight · ∂variance/∂z.
template <class S, int D>
S vicreg_variance(const Rows<S, D>& z, VicRegWorkspace<S, D>& ws, Rows<S, D>* dz = nullptr, S weight = S(1),
                  double hinge = 1.0, double epsilon = 1e-4) {
  assert(!dz || (dz->rows() == z.rows()));
  detail::vicreg_centre(z, ws);
  return detail::vicreg_variance_centred(ws, dz, weight, hinge, epsilon);
}

// z: N × D  →  the covariance term; when dz (N × D) is given, dz += weight · ∂covariance/∂z.
template <class S, int D>
S vicreg_covariance(const Rows<S, D>& z, VicRegWorkspace<S, D>& ws, Rows<S, D>* dz = nullptr, S weight = S(1)) {
  assert(!dz || (dz->rows() == z.rows()));
  detail::vicreg_centre(z, ws);
  return detail::vicreg_covariance_centred(ws, dz, weight);
}

template <class S>
struct VicRegLoss {
  S variance;
  S covariance;
  S total;  // μ·variance + ν·covariance
};

// z: N × D  →  both terms; writes dz = μ·∂variance/∂z + ν·∂covariance/∂z (dz must not alias z).
template <class S, int D>
VicRegLoss<S> vicreg_loss(const Rows<S, D>& z, VicRegWorkspace<S, D>& ws, Rows<S, D>& dz,
                          const VicRegConfig& config = {}) {
  detail::vicreg_centre(z, ws);
  dz.resize(z.rows(), D);
  dz.setZero();
  const S variance =
      detail::vicreg_variance_centred(ws, &dz, S(config.variance_weight), config.hinge, config.epsilon);
  const S covariance = detail::vicreg_covariance_centred(ws, &dz, S(config.covariance_weight));
  return {variance, covariance,
          S(config.variance_weight) * variance + S(config.covariance_weight) * covariance};
}

}  // namespace gcrl::nn
