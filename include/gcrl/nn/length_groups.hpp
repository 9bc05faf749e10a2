// A batch of key-padded sequences, sorted by visible length (longest first, ties in batch
// order) and cut into groups of a fixed size. A training step that runs each group only as
// long as its longest sequence never computes the hidden tail of a short one; where nothing
// reads a hidden position (its key is masked everywhere, and no loss sits on it) the loss and
// every gradient are those of the padded batch. A group's activations are also a fraction of
// the batch's, small enough to stay in cache between one layer and the next.
#pragma once

#include <algorithm>
#include <numeric>
#include <span>
#include <string>
#include <vector>

#include "gcrl/core/error.hpp"

namespace gcrl::nn {

class LengthGroups {
 public:
  // visible[b]: the visible positions of sequence b (at least 1).
  void assign(std::span<const int> visible, int group_size) {
    if (group_size < 1) throw Error("length groups: group size " + std::to_string(group_size) + " (needs >= 1)");
    visible_.assign(visible.begin(), visible.end());
    order_.resize(visible_.size());
    std::iota(order_.begin(), order_.end(), 0);
    std::stable_sort(order_.begin(), order_.end(),
                     [&](int a, int b) { return visible_[std::size_t(a)] > visible_[std::size_t(b)]; });
    group_size_ = group_size;
  }

  int groups() const { return (int(order_.size()) + group_size_ - 1) / group_size_; }
  int size(int group) const { return std::min(group_size_, int(order_.size()) - group * group_size_); }
  // Batch indices of the group's sequences, the longest first.
  std::span<const int> members(int group) const {
    return std::span<const int>(order_).subspan(std::size_t(group) * std::size_t(group_size_), std::size_t(size(group)));
  }
  // Positions the group runs: its longest sequence's.
  int longest(int group) const { return visible_[std::size_t(members(group)[0])]; }

 private:
  std::vector<int> visible_, order_;
  int group_size_ = 1;
};

}  // namespace gcrl::nn
