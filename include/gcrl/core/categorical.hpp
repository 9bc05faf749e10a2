// A categorical distribution given by logits: greedy choice, sampling from the softmax,
// and entropy (in nats), as a discrete policy head needs them.
#pragma once

#include <cmath>

#include "gcrl/core/action_mode.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl {

template <class Derived>
int argmax(const Eigen::MatrixBase<Derived>& logits) {
  Eigen::Index best = 0;
  logits.maxCoeff(&best);
  return static_cast<int>(best);
}

// One draw from softmax(logits) using one uniform number.
template <class Derived>
int sample_softmax(const Eigen::MatrixBase<Derived>& logits, Rng& rng) {
  using S = typename Derived::Scalar;
  const S max_logit = logits.maxCoeff();
  double total = 0.0;
  for (Eigen::Index i = 0; i < logits.size(); ++i) total += std::exp(double(logits(i) - max_logit));
  double threshold = rng.uniform() * total;
  for (Eigen::Index i = 0; i < logits.size(); ++i) {
    threshold -= std::exp(double(logits(i) - max_logit));
    if (threshold < 0) return static_cast<int>(i);
  }
  return static_cast<int>(logits.size() - 1);
}

template <class Derived>
double softmax_entropy(const Eigen::MatrixBase<Derived>& logits) {
  using S = typename Derived::Scalar;
  const S max_logit = logits.maxCoeff();
  double total = 0.0, weighted = 0.0;
  for (Eigen::Index i = 0; i < logits.size(); ++i) {
    const double shifted = double(logits(i) - max_logit);
    const double e = std::exp(shifted);
    total += e;
    weighted += e * shifted;
  }
  return std::log(total) - weighted / total;
}

template <class Derived>
int select_action(const Eigen::MatrixBase<Derived>& logits, ActionMode mode, Rng& rng) {
  return mode == ActionMode::Greedy ? argmax(logits) : sample_softmax(logits, rng);
}

}  // namespace gcrl
