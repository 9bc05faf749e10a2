// The parameter arena: all of a model's parameters in one contiguous, aligned buffer,
// with a second buffer of the same layout for their gradients (DESIGN.md §3).
// Layers carve named tensors out of it at construction and keep Eigen::Map views, so
// zeroing gradients, optimizer steps, gradient clipping, EMA updates and checkpoints
// are each a single loop over one span, and every layer gets them for free.
#pragma once

#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "gcrl/core/aligned_allocator.hpp"
#include "gcrl/core/error.hpp"

namespace gcrl {

struct TensorInfo {
  std::string name;             // PyTorch state_dict name where a PyTorch twin exists
  std::vector<std::int64_t> shape;
  std::size_t offset = 0;       // in scalars, from the start of the arena
  std::size_t size = 0;         // product of shape
};

template <class S>
class ParameterArena {
 public:
  // Tensors start on 64-byte boundaries, so every tensor is aligned for AVX-512.
  static constexpr std::size_t alignment_scalars = 64 / sizeof(S) > 0 ? 64 / sizeof(S) : 1;
  static constexpr std::size_t footprint(std::size_t size) {
    return (size + alignment_scalars - 1) / alignment_scalars * alignment_scalars;
  }

  explicit ParameterArena(std::size_t capacity)
      : values_(capacity, S(0)), grads_(capacity, S(0)), value_data_(values_.data()), capacity_(capacity) {}

  // A replica for data-parallel training: `shared`'s values (not copied: the same memory) with
  // gradients of its own. A model built on it carves the same tensors in the same order, so
  // it computes with the shared weights and writes its gradients here. `shared` must outlive it.
  struct SharedValues {};
  ParameterArena(ParameterArena& shared, SharedValues)
      : grads_(shared.capacity_, S(0)), value_data_(shared.value_data_), capacity_(shared.capacity_),
        shared_(&shared) {}

  // Layers point into the buffers: no copies. A move keeps the buffers where they are.
  ParameterArena(const ParameterArena&) = delete;
  ParameterArena& operator=(const ParameterArena&) = delete;
  ParameterArena(ParameterArena&&) noexcept = default;
  ParameterArena& operator=(ParameterArena&&) noexcept = default;

  struct Slice {
    S* value;
    S* grad;
  };

  // Carves the next tensor; its footprint must have been counted in the capacity.
  Slice take(std::string name, std::initializer_list<std::int64_t> shape) {
    std::size_t size = 1;
    for (auto extent : shape) size *= static_cast<std::size_t>(extent);
    if (used_ + footprint(size) > capacity_)
      throw Error("parameter arena overflow while adding '" + name + "' (capacity " + std::to_string(capacity_) +
                  ")");
    if (shared_ != nullptr && (tensors_.size() >= shared_->tensors_.size() ||
                               shared_->tensors_[tensors_.size()].name != name ||
                               shared_->tensors_[tensors_.size()].size != size))
      throw Error("replica arena: '" + name + "' is not the shared arena's next tensor");
    tensors_.push_back(TensorInfo{std::move(name), std::vector<std::int64_t>(shape), used_, size});
    Slice slice{value_data_ + used_, grads_.data() + used_};
    used_ += footprint(size);
    return slice;
  }

  std::span<S> values() { return {value_data_, capacity_}; }
  std::span<const S> values() const { return {value_data_, capacity_}; }
  std::span<S> grads() { return {grads_.data(), grads_.size()}; }
  std::span<const S> grads() const { return {grads_.data(), grads_.size()}; }
  const std::vector<TensorInfo>& tensors() const { return tensors_; }
  std::size_t used() const { return used_; }

  // Number of real parameters (padding excluded).
  std::size_t parameter_count() const {
    std::size_t count = 0;
    for (const auto& tensor : tensors_) count += tensor.size;
    return count;
  }

  const TensorInfo* find(const std::string& name) const {
    for (const auto& tensor : tensors_)
      if (tensor.name == name) return &tensor;
    return nullptr;
  }
  std::span<S> value_of(const TensorInfo& tensor) { return {value_data_ + tensor.offset, tensor.size}; }
  std::span<S> grad_of(const TensorInfo& tensor) { return {grads_.data() + tensor.offset, tensor.size}; }
  std::span<const S> value_of(const TensorInfo& tensor) const {
    return {value_data_ + tensor.offset, tensor.size};
  }
  std::span<const S> grad_of(const TensorInfo& tensor) const {
    return {grads_.data() + tensor.offset, tensor.size};
  }

  void zero_grad() { std::fill(grads_.begin(), grads_.end(), S(0)); }

  bool same_layout(const ParameterArena& other) const {
    if (tensors_.size() != other.tensors_.size() || capacity_ != other.capacity_) return false;
    for (std::size_t i = 0; i < tensors_.size(); ++i)
      if (tensors_[i].name != other.tensors_[i].name || tensors_[i].shape != other.tensors_[i].shape)
        return false;
    return true;
  }

  void copy_values_from(const ParameterArena& other) {
    if (!same_layout(other)) throw Error("cannot copy parameters between models of different layouts");
    std::copy(other.value_data_, other.value_data_ + other.capacity_, value_data_);
  }

 private:
  std::vector<S, AlignedAllocator<S>> values_;  // empty in a replica
  std::vector<S, AlignedAllocator<S>> grads_;
  S* value_data_;                               // values_, or the shared arena's (a move keeps both)
  std::size_t capacity_;
  const ParameterArena* shared_ = nullptr;
  std::vector<TensorInfo> tensors_;
  std::size_t used_ = 0;
};

}  // namespace gcrl
