// The actions a policy's training forward predicts over one batch: the argmax of each decoded
// row's logits, counted per action. A policy collapsed to one action predicts it for every row
// of every batch while its loss can still fall, so the number of distinct predictions per
// batch is the training-side sign of collapse (SPEC.md, Arc 1); evaluate.hpp has the acting side.
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>

#include <Eigen/Core>

namespace gcrl {

template <int NumActions>
class PredictedActions {
 public:
  void clear() { counts_.fill(0); }

  // Counts the argmax of each row of `logits` (rows × NumActions).
  template <class Logits>
  void add(const Eigen::MatrixBase<Logits>& logits) {
    static_assert(Logits::ColsAtCompileTime == NumActions, "one logit per action");
    for (Eigen::Index r = 0; r < logits.rows(); ++r) {
      Eigen::Index action = 0;
      logits.row(r).maxCoeff(&action);
      ++counts_[std::size_t(action)];
    }
  }
  void add(const PredictedActions& other) {
    for (int a = 0; a < NumActions; ++a) counts_[std::size_t(a)] += other.counts_[std::size_t(a)];
  }

  std::int64_t count(int action) const { return counts_[std::size_t(action)]; }
  std::int64_t rows() const {
    std::int64_t total = 0;
    for (auto c : counts_) total += c;
    return total;
  }
  // Actions predicted for at least one row.
  int distinct() const { return int(std::count_if(counts_.begin(), counts_.end(), [](auto c) { return c > 0; })); }
  // The most predicted action's share of the rows (0 when nothing was counted).
  double top_share() const {
    const auto total = rows();
    return total ? double(*std::max_element(counts_.begin(), counts_.end())) / double(total) : 0.0;
  }

 private:
  std::array<std::int64_t, NumActions> counts_{};
};

}  // namespace gcrl
