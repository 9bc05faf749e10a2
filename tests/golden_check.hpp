// Helpers for golden tests against PyTorch fixtures: read a tensor into a Rows matrix, and
// compare within 1e-5 relative (entries near zero judged against a tenth of the tensor's
// largest magnitude, so float rounding of a tiny entry does not fail the test).
#pragma once

#include <algorithm>
#include <cmath>
#include <span>
#include <string>

#include <doctest/doctest.h>

#include "gcrl/core/safetensors.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl::testing {

template <class S, int D>
Rows<S, D> read_rows(SafetensorsFile& file, const std::string& name) {
  const auto& entry = file.entry(name);
  REQUIRE(entry.shape.size() == 2);
  REQUIRE(entry.shape[1] == D);
  Rows<S, D> rows(entry.shape[0], D);
  file.read(name, entry.shape, std::span<S>(rows.data(), std::size_t(rows.size())));
  return rows;
}

inline void check_close(std::span<const float> actual, std::span<const float> expected, const std::string& what,
                        float tolerance = 1e-5f) {
  REQUIRE(actual.size() == expected.size());
  float scale = 0;
  for (float e : expected) scale = std::max(scale, std::abs(e));
  int bad = 0;
  float worst = 0;
  for (std::size_t i = 0; i < actual.size(); ++i) {
    const float reference = std::max(std::abs(expected[i]), 0.1f * scale);
    const float error = std::abs(actual[i] - expected[i]);
    if (error > tolerance * reference) ++bad;
    worst = std::max(worst, error / reference);
  }
  INFO(what, ": worst relative error ", worst);
  CHECK(bad == 0);
}

template <int D>
void check_close(const Rows<float, D>& actual, std::span<const float> expected, const std::string& what,
                 float tolerance = 1e-5f) {
  check_close(std::span<const float>(actual.data(), std::size_t(actual.size())), expected, what, tolerance);
}

}  // namespace gcrl::testing
