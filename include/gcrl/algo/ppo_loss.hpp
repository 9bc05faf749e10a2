// PPO's loss on one minibatch (Schulman et al. 2017, eq. 7 and 9), written, as cleanRL's
// ppo.py writes it, in terms of per-sample quantities the policy computes: the new
// log-probabilities, entropies and values. Returns the loss's parts and writes its derivative
// with respect to each of them, which the policy's backward turns into parameter gradients.
//
//   ratio      ρ = exp(log π − log π_old)
//   policy     L_π = mean(max(−A·ρ, −A·clip(ρ, 1 − ε, 1 + ε)))
//   value      L_V = ½·mean(max((V − R)², (V_old + clip(V − V_old, −ε, ε) − R)²))   (clipped)
//              L_V = ½·mean((V − R)²)                                               (unclipped)
//   total      L = L_π − c_H·mean(H) + c_V·L_V
// Advantages A are passed already normalised when the caller wants that.
#pragma once

#include <algorithm>
#include <cassert>
#include <cmath>
#include <span>

namespace gcrl::algo::ppo {

struct LossCoefficients {
  double clip_coef = 0.2;
  bool clip_value_loss = true;
  double entropy_coef = 0.01;
  double value_coef = 0.5;
};

struct LossParts {
  double total = 0.0;
  double policy = 0.0;
  double value = 0.0;
  double entropy = 0.0;        // mean entropy
  double approx_kl = 0.0;      // mean((ρ − 1) − log ρ), cleanRL's "approx_kl"
  double clip_fraction = 0.0;  // share of samples with |ρ − 1| > ε
};

inline LossParts clipped_loss(std::span<const double> log_prob, std::span<const double> entropy,
                              std::span<const double> value, std::span<const double> old_log_prob,
                              std::span<const double> old_value, std::span<const double> advantages,
                              std::span<const double> returns, const LossCoefficients& c,
                              std::span<double> dlog_prob, std::span<double> dentropy, std::span<double> dvalue) {
  const std::size_t batch = log_prob.size();
  assert(batch > 0 && entropy.size() == batch && value.size() == batch && old_log_prob.size() == batch);
  assert(old_value.size() == batch && advantages.size() == batch && returns.size() == batch);
  assert(dlog_prob.size() == batch && dentropy.size() == batch && dvalue.size() == batch);
  const double inv = 1.0 / double(batch);
  LossParts parts;
  for (std::size_t i = 0; i < batch; ++i) {
    const double log_ratio = log_prob[i] - old_log_prob[i];
    const double ratio = std::exp(log_ratio);
    const double a = advantages[i];
    const double unclipped = -a * ratio;
    const double clipped_ratio = std::clamp(ratio, 1.0 - c.clip_coef, 1.0 + c.clip_coef);
    const double clipped = -a * clipped_ratio;
    parts.policy += std::max(unclipped, clipped) * inv;
    // d/dlogπ = dρ·ρ; the clipped branch passes a gradient only inside the clip range.
    const bool inside = ratio >= 1.0 - c.clip_coef && ratio <= 1.0 + c.clip_coef;
    const double dratio = unclipped >= clipped ? -a : (inside ? -a : 0.0);
    dlog_prob[i] = dratio * ratio * inv;
    parts.approx_kl += ((ratio - 1.0) - log_ratio) * inv;
    if (std::abs(ratio - 1.0) > c.clip_coef) parts.clip_fraction += inv;

    const double error = value[i] - returns[i];
    if (c.clip_value_loss) {
      const double step = value[i] - old_value[i];
      const double clipped_value = old_value[i] + std::clamp(step, -c.clip_coef, c.clip_coef);
      const double clipped_error = clipped_value - returns[i];
      if (error * error >= clipped_error * clipped_error) {
        parts.value += 0.5 * error * error * inv;
        dvalue[i] = c.value_coef * error * inv;
      } else {
        parts.value += 0.5 * clipped_error * clipped_error * inv;
        const bool value_inside = step >= -c.clip_coef && step <= c.clip_coef;
        dvalue[i] = value_inside ? c.value_coef * clipped_error * inv : 0.0;
      }
    } else {
      parts.value += 0.5 * error * error * inv;
      dvalue[i] = c.value_coef * error * inv;
    }
    parts.entropy += entropy[i] * inv;
    dentropy[i] = -c.entropy_coef * inv;
  }
  parts.total = parts.policy - c.entropy_coef * parts.entropy + c.value_coef * parts.value;
  return parts;
}

// Normalises in place to mean 0 and standard deviation 1 (torch's unbiased std, + 1e-8).
inline void normalize_advantages(std::span<double> advantages) {
  const std::size_t n = advantages.size();
  if (n < 2) return;
  double mean = 0.0;
  for (double a : advantages) mean += a;
  mean /= double(n);
  double variance = 0.0;
  for (double a : advantages) variance += (a - mean) * (a - mean);
  const double stddev = std::sqrt(variance / double(n - 1));
  for (double& a : advantages) a = (a - mean) / (stddev + 1e-8);
}

}  // namespace gcrl::algo::ppo
