// Global gradient-norm clipping, as torch.nn.utils.clip_grad_norm_: when the L2 norm of
// all gradients together exceeds max_norm, scale them by max_norm / (norm + 1e-6).
#pragma once

#include <cmath>

#include "gcrl/core/parameter_arena.hpp"

namespace gcrl::nn {

// Returns the norm before clipping.
template <class S>
double clip_gradient_norm(ParameterArena<S>& parameters, double max_norm) {
  auto grads = parameters.grads();
  double sum_of_squares = 0.0;
  for (S g : grads) sum_of_squares += double(g) * double(g);
  const double norm = std::sqrt(sum_of_squares);
  const double scale = max_norm / (norm + 1e-6);
  if (scale < 1.0)
    for (S& g : grads) g *= S(scale);
  return norm;
}

}  // namespace gcrl::nn
