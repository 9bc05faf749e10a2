// The two halves of a benchmark batch, for nn::BatchHalves: half `part` (0 or 1) of a batch of
// 2·half sequences stored `per` rows (or entries) each. The halves must be equal (each half's
// mean loss then weighs 0.5), so an odd batch is refused.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "gcrl/core/error.hpp"

namespace gcrl::bench {

inline void require_halves(std::size_t size, int half, int per) {
  if (size != std::size_t(2) * std::size_t(half) * std::size_t(per))
    throw Error("batch halves: " + std::to_string(size) + " entries are not two halves of " + std::to_string(half) +
                " sequences of " + std::to_string(per));
}

template <class Matrix>
Matrix half_rows(const Matrix& m, int part, int half, int per = 1) {
  require_halves(std::size_t(m.rows()), half, per);
  return m.middleRows(Eigen::Index(part) * half * per, Eigen::Index(half) * per);
}

template <class T>
std::vector<T> half_of(const std::vector<T>& v, int part, int half, int per = 1) {
  require_halves(v.size(), half, per);
  const auto first = v.begin() + std::ptrdiff_t(part) * half * per;
  return {first, first + std::ptrdiff_t(half) * per};
}

}  // namespace gcrl::bench
