// Losses, each returning the batch-mean loss and writing its gradient w.r.t. the input,
// with PyTorch's default reduction ("mean"), so values and gradients match F.cross_entropy
// and F.mse_loss.
#pragma once

#include <cassert>
#include <cmath>
#include <span>

#include "gcrl/core/tensor.hpp"

namespace gcrl::nn {

// logits: B × N, targets: B class indices in [0, N)  →  mean cross-entropy;
// dlogits = (softmax(logits) − onehot(target)) / B   (dlogits may alias logits)
template <class S, int N>
S softmax_cross_entropy(const Rows<S, N>& logits, std::span<const int> targets, Rows<S, N>& dlogits) {
  const auto batch = logits.rows();
  assert(static_cast<std::size_t>(batch) == targets.size());
  dlogits.resize(batch, N);
  double total = 0.0;
  const S inv_batch = S(1) / S(batch);
  for (Eigen::Index r = 0; r < batch; ++r) {
    const int target = targets[static_cast<std::size_t>(r)];
    assert(target >= 0 && target < N);
    const S max_logit = logits.row(r).maxCoeff();
    const S target_logit = logits(r, target);
    dlogits.row(r) = (logits.row(r).array() - max_logit).exp();
    const S sum = dlogits.row(r).sum();
    total += double(std::log(sum) + max_logit - target_logit);
    dlogits.row(r) *= inv_batch / sum;
    dlogits(r, target) -= inv_batch;
  }
  return S(total / double(batch));
}

// prediction, target: B × D  →  mean over all B·D squared errors; dprediction = 2(p − t)/(B·D)
template <class S, int D>
S mean_squared_error(const Rows<S, D>& prediction, const Rows<S, D>& target, Rows<S, D>& dprediction) {
  assert(prediction.rows() == target.rows());
  const auto count = S(prediction.size());
  dprediction = prediction - target;
  const S loss = dprediction.squaredNorm() / count;
  dprediction *= S(2) / count;
  return loss;
}

}  // namespace gcrl::nn
