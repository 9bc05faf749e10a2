// A transition replay buffer, as off-policy algorithms (SAC, TD3, DQN) keep their experience:
// a fixed-capacity ring of (s, a, r, s', terminated) rows; once full, a new transition
// replaces the oldest. Batches are drawn uniformly (with replacement) from the filled rows.
//
// Gymnasium's semantics decide what a row stores: `terminated` (a terminal state, whose value
// is zero) is kept and becomes the batch's bootstrap mask 1 − terminated; `truncated` (a time
// limit) is not stored at all, because the value of s' still counts: a truncated transition
// bootstraps like any other. Rows are stored in the learner's scalar type S, so a batch (a
// TransitionBatch, core/transition_batch.hpp) is a plain copy.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/core/transition_batch.hpp"

namespace gcrl::algo {

template <class S, int ObsDim, int ActionDim>
class ReplayBuffer {
 public:
  using Batch = TransitionBatch<S, ObsDim, ActionDim>;

  explicit ReplayBuffer(std::int64_t capacity) : capacity_(capacity) {
    if (capacity <= 0) throw Error("replay buffer capacity must be positive (found " + std::to_string(capacity) + ")");
    observations_.resize(capacity, ObsDim);
    actions_.resize(capacity, ActionDim);
    rewards_.resize(capacity, 1);
    next_observations_.resize(capacity, ObsDim);
    terminated_.assign(std::size_t(capacity), 0);
  }

  std::int64_t capacity() const { return capacity_; }
  std::int64_t size() const { return size_; }
  std::int64_t transitions_added() const { return added_; }
  std::int64_t next_slot() const { return next_; }

  // observation, next_observation: ObsDim values; action: ActionDim values (any Eigen vectors).
  template <class ObsVec, class ActionVec>
  void add(const ObsVec& observation, const ActionVec& action, double reward, const ObsVec& next_observation,
           bool terminated) {
    const Eigen::Index row = next_;
    for (int i = 0; i < ObsDim; ++i) {
      observations_(row, i) = S(observation[i]);
      next_observations_(row, i) = S(next_observation[i]);
    }
    for (int j = 0; j < ActionDim; ++j) actions_(row, j) = S(action[j]);
    rewards_(row, 0) = S(reward);
    terminated_[std::size_t(row)] = terminated ? 1 : 0;
    next_ = (next_ + 1) % capacity_;
    if (size_ < capacity_) ++size_;
    ++added_;
  }

  // batch_size rows drawn uniformly from the filled ones; `batch` is resized (a no-op when it
  // already has batch_size rows, so a steady-state draw allocates nothing).
  void sample(int batch_size, Rng& rng, Batch& batch) const {
    if (size_ == 0) throw Error("cannot sample from an empty replay buffer");
    batch.resize(batch_size);
    for (Eigen::Index r = 0; r < batch_size; ++r) {
      const auto row = static_cast<Eigen::Index>(rng.below(std::uint64_t(size_)));
      batch.observations.row(r) = observations_.row(row);
      batch.actions.row(r) = actions_.row(row);
      batch.rewards(r, 0) = rewards_(row, 0);
      batch.next_observations.row(r) = next_observations_.row(row);
      batch.bootstrap(r, 0) = terminated_[std::size_t(row)] ? S(0) : S(1);
    }
  }

  // Row i of the ring (0 <= i < size(); slot order, not age), for tests and inspection.
  auto observation(std::int64_t i) const { return observations_.row(i); }
  auto action(std::int64_t i) const { return actions_.row(i); }
  S reward(std::int64_t i) const { return rewards_(i, 0); }
  auto next_observation(std::int64_t i) const { return next_observations_.row(i); }
  bool terminated(std::int64_t i) const { return terminated_[std::size_t(i)] != 0; }

  // Checkpointing: only the filled rows are written.
  void write(SafetensorsWriter& writer, const std::string& prefix) const {
    const auto n = static_cast<std::size_t>(size_);
    writer.add(prefix + "observations", {size_, ObsDim}, std::span<const S>(observations_.data(), n * ObsDim));
    writer.add(prefix + "actions", {size_, ActionDim}, std::span<const S>(actions_.data(), n * ActionDim));
    writer.add(prefix + "rewards", {size_}, std::span<const S>(rewards_.data(), n));
    writer.add(prefix + "next_observations", {size_, ObsDim},
               std::span<const S>(next_observations_.data(), n * ObsDim));
    writer.add(prefix + "terminated", {size_}, std::span<const std::uint8_t>(terminated_.data(), n));
    writer.add(prefix + "cursor", {4}, std::vector<std::int64_t>{next_, size_, added_, capacity_});
  }

  // Reads what write() wrote into this buffer, which must have the same capacity. A refused
  // file may leave the buffer partly overwritten: stage into a fresh buffer (as sac::Run does).
  void read(SafetensorsFile& file, const std::string& prefix) {
    const auto cursor = file.read_vector<std::int64_t>(prefix + "cursor");
    if (cursor.size() != 4) throw Error(file.path() + ": malformed replay buffer cursor '" + prefix + "cursor'");
    if (cursor[3] != capacity_)
      throw Error(file.path() + ": the checkpoint's replay buffer has capacity " + std::to_string(cursor[3]) +
                  ", this run's buffer_capacity is " + std::to_string(capacity_));
    const std::int64_t size = cursor[1];
    if (size < 0 || size > capacity_ || cursor[0] < 0 || cursor[0] >= capacity_ || cursor[2] < size)
      throw Error(file.path() + ": replay buffer cursor does not fit a buffer of capacity " +
                  std::to_string(capacity_));
    const auto n = static_cast<std::size_t>(size);
    file.read(prefix + "observations", {size, ObsDim}, std::span<S>(observations_.data(), n * ObsDim));
    file.read(prefix + "actions", {size, ActionDim}, std::span<S>(actions_.data(), n * ActionDim));
    file.read(prefix + "rewards", {size}, std::span<S>(rewards_.data(), n));
    file.read(prefix + "next_observations", {size, ObsDim}, std::span<S>(next_observations_.data(), n * ObsDim));
    file.read(prefix + "terminated", {size}, std::span<std::uint8_t>(terminated_.data(), n));
    next_ = cursor[0];
    size_ = size;
    added_ = cursor[2];
  }

  // Empties the buffer (keeps its memory).
  void clear() {
    next_ = 0;
    size_ = 0;
    added_ = 0;
  }

 private:
  std::int64_t capacity_;
  Rows<S, ObsDim> observations_;
  Rows<S, ActionDim> actions_;
  Rows<S, 1> rewards_;
  Rows<S, ObsDim> next_observations_;
  std::vector<std::uint8_t> terminated_;
  std::int64_t next_ = 0;
  std::int64_t size_ = 0;
  std::int64_t added_ = 0;
};

}  // namespace gcrl::algo
