// A FIFO ring buffer of whole fixed-length trajectories, as GCSL stores its experience:
// each holds the states s_0..s_{H-1} and the actions a_0..a_{H-1} taken in them. When full,
// a new trajectory replaces the oldest. States are stored as float (the policy's input
// precision) to keep a full 20,000-trajectory buffer small.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "gcrl/core/error.hpp"
#include "gcrl/core/safetensors.hpp"

namespace gcrl::algo {

template <int ObsDim>
class TrajectoryBuffer {
 public:
  TrajectoryBuffer(int capacity, int horizon)
      : capacity_(capacity), horizon_(horizon),
        states_(std::size_t(capacity) * std::size_t(horizon) * ObsDim),
        actions_(std::size_t(capacity) * std::size_t(horizon)) {
    if (capacity <= 0 || horizon < 2) throw Error("trajectory buffer needs capacity > 0 and horizon >= 2");
  }

  int capacity() const { return capacity_; }
  int horizon() const { return horizon_; }
  int size() const { return size_; }
  std::int64_t trajectories_added() const { return added_; }

  // states: H × ObsDim row-major, actions: H.
  void add(std::span<const float> states, std::span<const int> actions) {
    if (states.size() != std::size_t(horizon_) * ObsDim || actions.size() != std::size_t(horizon_))
      throw Error("trajectory of the wrong length for the buffer");
    const auto slot = std::size_t(next_);
    std::copy(states.begin(), states.end(), states_.begin() + std::ptrdiff_t(slot * states.size()));
    std::copy(actions.begin(), actions.end(), actions_.begin() + std::ptrdiff_t(slot * actions.size()));
    next_ = (next_ + 1) % capacity_;
    if (size_ < capacity_) ++size_;
    ++added_;
  }

  // Row t of trajectory i (0 <= i < size(); the order of slots is the ring's, not age).
  const float* state(int trajectory, int t) const {
    return states_.data() + (std::size_t(trajectory) * std::size_t(horizon_) + std::size_t(t)) * ObsDim;
  }
  int action(int trajectory, int t) const {
    return actions_[std::size_t(trajectory) * std::size_t(horizon_) + std::size_t(t)];
  }

  // Checkpointing: only the filled slots are written.
  void write(SafetensorsWriter& writer, const std::string& prefix) const {
    const auto filled = std::size_t(size_) * std::size_t(horizon_);
    writer.add(prefix + "states", {size_, horizon_, ObsDim}, std::span<const float>(states_.data(), filled * ObsDim));
    std::vector<std::int32_t> actions(actions_.begin(), actions_.begin() + std::ptrdiff_t(filled));
    writer.add(prefix + "actions", {size_, horizon_}, actions);
    writer.add(prefix + "cursor", {3}, std::vector<std::int64_t>{next_, size_, added_});
  }

  void read(SafetensorsFile& file, const std::string& prefix) {
    const auto cursor = file.read_vector<std::int64_t>(prefix + "cursor");
    if (cursor.size() != 3 || cursor[1] < 0 || cursor[1] > capacity_ || cursor[0] < 0 || cursor[0] >= capacity_)
      throw Error(file.path() + ": buffer cursor does not fit a buffer of capacity " + std::to_string(capacity_));
    const auto size = static_cast<int>(cursor[1]);
    const auto filled = std::size_t(size) * std::size_t(horizon_);
    file.read(prefix + "states", {size, horizon_, ObsDim}, std::span<float>(states_.data(), filled * ObsDim));
    std::vector<std::int32_t> actions(filled);
    file.read(prefix + "actions", {size, horizon_}, std::span<std::int32_t>(actions));
    std::copy(actions.begin(), actions.end(), actions_.begin());
    next_ = static_cast<int>(cursor[0]);
    size_ = size;
    added_ = cursor[2];
  }

 private:
  int capacity_;
  int horizon_;
  std::vector<float> states_;
  std::vector<int> actions_;
  int next_ = 0;
  int size_ = 0;
  std::int64_t added_ = 0;
};

}  // namespace gcrl::algo
