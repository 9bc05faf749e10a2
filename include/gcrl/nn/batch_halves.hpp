// Training a model on two cores by halves of its batch. A replica of the model, built over
// the same weights (ParameterArena's SharedValues: the same memory, gradients of its own),
// runs the second half's forward and backward on the pool's worker while the model runs the
// first half on the caller; then each core adds half of the replica's gradients to the
// model's. Per step only the gradients cross between the cores, once, where splitting every
// matrix product moves each activation between them several times. The gradients are one
// thread's up to rounding (a half's mean loss weighs in by its share of the rows).
//
//   nn::BatchHalves<float, Network> halves(arena, "net");      // the replica: Network(replica_arena, "net")
//   halves.run(arena, network, [&](int part, Network& model) noexcept { ...one half's pass... });
#pragma once

#include <cstddef>
#include <utility>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/nn/thread_pool.hpp"

namespace gcrl::nn {

// into.grads() += from.grads(), the two halves of the buffer on the pool's two threads (each
// core sums the half it will read next). The arenas have the same layout.
template <class S>
void add_gradients(ParameterArena<S>& into, const ParameterArena<S>& from) {
  auto sum = [&](int part, int parts) noexcept {
    const auto grads = into.grads();
    const auto other = from.grads();
    const std::size_t begin = grads.size() * std::size_t(part) / std::size_t(parts);
    const std::size_t end = grads.size() * std::size_t(part + 1) / std::size_t(parts);
    for (std::size_t i = begin; i < end; ++i) grads[i] += other[i];
  };
  parallel_for(2, sum);
}

// pass(0) on the caller and pass(1) on the pool's worker, which first zeroes `replica`'s
// gradients (on the core that fills them). pass must not throw.
template <class S, class Pass>
void on_two_cores(ParameterArena<S>& replica, Pass&& pass) {
  auto run = [&](int part, int) noexcept {
    if (part == 1) replica.zero_grad();
    pass(part);
  };
  parallel_for(2, run);
}

template <class S, class Model>
class BatchHalves {
 public:
  // The replica is Model(replica_arena, args...): the model's own constructor arguments, so it
  // carves the same tensors in the same order (checked by the arena). It must not initialise
  // the weights it shares.
  template <class... Args>
  explicit BatchHalves(ParameterArena<S>& shared, Args&&... args)
      : arena_(shared, typename ParameterArena<S>::SharedValues{}), replica_(arena_, std::forward<Args>(args)...) {}
  BatchHalves(const BatchHalves&) = delete;
  BatchHalves& operator=(const BatchHalves&) = delete;

  ParameterArena<S>& replica_parameters() { return arena_; }

  // Rows [first, first + count) of a batch of `size` rows for half `part` (0 or 1).
  static int first_row(int part, int size) { return part == 0 ? 0 : size / 2; }
  static int row_count(int part, int size) { return part == 0 ? size / 2 : size - size / 2; }

  // half(part, model) for part 0 with `model` (on the caller) and part 1 with the replica (on a
  // worker when the pool has one), then shared.grads() += the replica's. half must not throw
  // and accumulates its gradients as a one-thread pass would (into zeroed or running sums).
  template <class Half>
  void run(ParameterArena<S>& shared, Model& model, Half&& half) {
    on_two_cores(arena_, [&](int part) noexcept { half(part, part == 0 ? model : replica_); });
    add_gradients(shared, arena_);
  }

 private:
  ParameterArena<S> arena_;
  Model replica_;
};

}  // namespace gcrl::nn
