// Finite-difference gradient checks for the tests: central differences in double,
// compared with the analytic gradient by relative error |a − n| / max(|a| + |n|, floor).
#pragma once

#include <algorithm>
#include <cmath>
#include <functional>
#include <span>
#include <string>

#include <doctest/doctest.h>

#include "gcrl/core/parameter_arena.hpp"

namespace gcrl::testing {

inline double relative_error(double analytic, double numeric, double floor = 1e-7) {
  return std::abs(analytic - numeric) / std::max(std::abs(analytic) + std::abs(numeric), floor);
}

// Checks d loss / d values[i] against `analytic[i]` for every i (or every `stride`-th).
// `loss` must recompute the loss from `values` without touching `analytic`.
inline double max_gradient_error(std::span<double> values, std::span<const double> analytic,
                                 const std::function<double()>& loss, std::size_t stride = 1, double step = 1e-6,
                                 double floor = 1e-7) {
  double worst = 0.0;
  for (std::size_t i = 0; i < values.size(); i += stride) {
    const double original = values[i];
    values[i] = original + step;
    const double plus = loss();
    values[i] = original - step;
    const double minus = loss();
    values[i] = original;
    worst = std::max(worst, relative_error(analytic[i], (plus - minus) / (2 * step), floor));
  }
  return worst;
}

// Every tensor of an arena, each reported by name when it fails. Gradients smaller than
// `floor` are compared absolutely: a whole model's loss leaves finite differences a noise of
// about 1e-16·|loss|/step, which exactly-zero gradients (an attention key bias) would fail.
inline void check_arena_gradients(ParameterArena<double>& arena, const std::function<double()>& loss,
                                  double tolerance = 1e-6, std::size_t max_checks_per_tensor = 200,
                                  double floor = 1e-7) {
  for (const auto& tensor : arena.tensors()) {
    const std::size_t stride = std::max<std::size_t>(1, tensor.size / max_checks_per_tensor);
    const double error = max_gradient_error(arena.value_of(tensor), arena.grad_of(tensor), loss, stride, 1e-6, floor);
    INFO("tensor ", tensor.name);
    CHECK(error < tolerance);
  }
}

}  // namespace gcrl::testing
