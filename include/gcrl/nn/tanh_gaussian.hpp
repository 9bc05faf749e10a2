// The tanh-squashed diagonal Gaussian of SAC's actor (Haarnoja et al. 2018, arXiv:1801.01290,
// appendix C, "Enforcing action bounds"):
// given a mean μ and a raw log standard deviation ℓ per action dimension, and standard-normal
// noise ε (drawn by the caller, so the sample is a differentiable function of μ and ℓ: the
// reparameterisation trick),
//
//   log σ = clamp(ℓ, −20, 2),  u = μ + σ·ε,  a = tanh(u) ∈ (−1, 1)^A
//   log π(a|s) = Σ_j [ −½ε_j² − log σ_j − ½log 2π − log(1 − tanh²(u_j)) ]
//
// with the correction in the numerically stable form
//   log(1 − tanh²(u)) = 2(log 2 − u − softplus(−2u)) = 2(log 2 − |u| − log1p(exp(−2|u|))),
// finite for any u (the naive log(1 − a²) is −∞ once tanh rounds to ±1).
//
// backward takes dL/da and dL/dlog π (one per row) and gives dL/dμ and dL/dℓ:
//   g_u = dL/da ⊙ (1 − a²) + dL/dlog π · 2a          (d/du of −log(1 − tanh²u) is 2·tanh u)
//   dL/dμ = g_u,   dL/dℓ = (g_u ⊙ σ ⊙ ε − dL/dlog π) ⊙ [−20 ≤ ℓ ≤ 2]
// Activations are B × A rows; the scalar type is a template parameter like every layer's.
#pragma once

#include <cmath>
#include <numbers>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl::nn {

template <class S, int ActionDim>
struct TanhGaussian {
  static constexpr int action_dim = ActionDim;
  static constexpr double log_std_min = -20.0;
  static constexpr double log_std_max = 2.0;
  static constexpr double half_log_two_pi = 0.91893853320467274178;  // ½·log(2π)

  // What backward needs of the forward (and what the caller reads: action, log_prob).
  struct Cache {
    Rows<S, ActionDim> log_std;   // clamped
    Rows<S, ActionDim> std;       // σ = exp(log σ)
    Rows<S, ActionDim> action;    // a = tanh(u)
    Rows<S, ActionDim> terms;     // per-dimension log-density terms (forward), g_u (backward)
    Rows<S, 1> log_prob;          // Σ_j terms
    void resize(Eigen::Index rows) {
      log_std.resize(rows, ActionDim);
      std.resize(rows, ActionDim);
      action.resize(rows, ActionDim);
      terms.resize(rows, ActionDim);
      log_prob.resize(rows, 1);
    }
  };

  // Standard-normal noise for a batch, two values per Box–Muller draw (rng.normal() keeps one).
  static void sample_noise(Rng& rng, Rows<S, ActionDim>& noise) {
    S* data = noise.data();
    const Eigen::Index size = noise.size();
    for (Eigen::Index i = 0; i < size; i += 2) {
      const double radius = std::sqrt(-2.0 * std::log(1.0 - rng.uniform()));  // 1 − U in (0, 1]
      const double angle = 2.0 * std::numbers::pi * rng.uniform();
      data[i] = S(radius * std::cos(angle));
      if (i + 1 < size) data[i + 1] = S(radius * std::sin(angle));
    }
  }

  // mean, raw_log_std, noise: B × A  →  cache.action: B × A, cache.log_prob: B
  static void forward(const Rows<S, ActionDim>& mean, const Rows<S, ActionDim>& raw_log_std,
                      const Rows<S, ActionDim>& noise, Cache& cache) {
    const Eigen::Index rows = mean.rows();
    cache.resize(rows);
    cache.log_std.array() = raw_log_std.array().max(S(log_std_min)).min(S(log_std_max));
    cache.std.array() = cache.log_std.array().exp();
    // u lives in `action` until tanh overwrites it; the terms read |u| first.
    cache.action.array() = mean.array() + cache.std.array() * noise.array();
    const auto abs_u = cache.action.array().abs();
    cache.terms.array() = S(-0.5) * noise.array().square() - cache.log_std.array() - S(half_log_two_pi) -
                          S(2) * (S(std::numbers::ln2) - abs_u - (S(-2) * abs_u).exp().log1p());
    cache.action.array() = cache.action.array().tanh();
    cache.log_prob = cache.terms.rowwise().sum();
  }

  // The deterministic (evaluation) action, tanh(μ).
  static void mean_action(const Rows<S, ActionDim>& mean, Rows<S, ActionDim>& action) {
    action.resize(mean.rows(), ActionDim);
    action.array() = mean.array().tanh();
  }

  // raw_log_std, noise: the forward's inputs; daction: B × A, dlog_prob: B
  //   →  dmean, draw_log_std: B × A (overwritten). Reuses cache.terms as scratch.
  static void backward(const Rows<S, ActionDim>& raw_log_std, const Rows<S, ActionDim>& noise, Cache& cache,
                       const Rows<S, ActionDim>& daction, const Rows<S, 1>& dlog_prob, Rows<S, ActionDim>& dmean,
                       Rows<S, ActionDim>& draw_log_std) {
    const Eigen::Index rows = noise.rows();
    dmean.resize(rows, ActionDim);
    draw_log_std.resize(rows, ActionDim);
    auto& du = cache.terms;
    du.array() = daction.array() * (S(1) - cache.action.array().square()) +
                 S(2) * (cache.action.array().colwise() * dlog_prob.array());
    dmean = du;
    draw_log_std.array() = (du.array() * cache.std.array() * noise.array()).colwise() - dlog_prob.array();
    // torch.clamp's gradient: passed where the raw value lies inside the range (its ends included).
    const S* raw = raw_log_std.data();
    S* out = draw_log_std.data();
    for (Eigen::Index i = 0, n = draw_log_std.size(); i < n; ++i)
      if (raw[i] < S(log_std_min) || raw[i] > S(log_std_max)) out[i] = S(0);
  }
};

}  // namespace gcrl::nn
