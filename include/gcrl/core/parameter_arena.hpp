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

  explicit ParameterArena(std::size_t capacity) : values_(capacity, S(0)), grads_(capacity, S(0)) {}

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
    if (used_ + footprint(size) > values_.size())
      throw Error("parameter arena overflow while adding '" + name + "' (capacity " +
                  std::to_string(values_.size()) + ")");
    tensors_.push_back(TensorInfo{std::move(name), std::vector<std::int64_t>(shape), used_, size});
    Slice slice{values_.data() + used_, grads_.data() + used_};
    used_ += footprint(size);
    return slice;
  }

  std::span<S> values() { return {values_.data(), values_.size()}; }
  std::span<const S> values() const { return {values_.data(), values_.size()}; }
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
  std::span<S> value_of(const TensorInfo& tensor) { return {values_.data() + tensor.offset, tensor.size}; }
  std::span<S> grad_of(const TensorInfo& tensor) { return {grads_.data() + tensor.offset, tensor.size}; }
  std::span<const S> value_of(const TensorInfo& tensor) const {
    return {values_.data() + tensor.offset, tensor.size};
  }
  std::span<const S> grad_of(const TensorInfo& tensor) const {
    return {grads_.data() + tensor.offset, tensor.size};
  }

  void zero_grad() { std::fill(grads_.begin(), grads_.end(), S(0)); }

  bool same_layout(const ParameterArena& other) const {
    if (tensors_.size() != other.tensors_.size() || values_.size() != other.values_.size()) return false;
    for (std::size_t i = 0; i < tensors_.size(); ++i)
      if (tensors_[i].name != other.tensors_[i].name || tensors_[i].shape != other.tensors_[i].shape)
        return false;
    return true;
  }

  void copy_values_from(const ParameterArena& other) {
    if (!same_layout(other)) throw Error("cannot copy parameters between models of different layouts");
    std::copy(other.values_.begin(), other.values_.end(), values_.begin());
  }

 private:
  std::vector<S, AlignedAllocator<S>> values_;
  std::vector<S, AlignedAllocator<S>> grads_;
  std::vector<TensorInfo> tensors_;
  std::size_t used_ = 0;
};

}  // namespace gcrl
