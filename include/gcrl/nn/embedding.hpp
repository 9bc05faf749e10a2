// A learned lookup table, as nn.Embedding(Num, D): row i of "<name>.weight" [Num × D] is
// the vector of index i. Used for the Decision Transformer's timestep embedding, learned
// positions (positional_encoding.hpp) and the single-action decoder's learned query token.
// The backward scatters: row i of the gradient accumulates every dy row that looked i up.
#pragma once

#include <cassert>
#include <span>
#include <string>

#include "gcrl/core/error.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl::nn {

template <class S, int Num, int D>
class Embedding {
 public:
  static constexpr int num_embeddings = Num;
  static constexpr int embedding_dim = D;
  static constexpr std::size_t arena_size = ParameterArena<S>::footprint(std::size_t(Num) * D);

  using Table = Eigen::Map<Fixed<S, Num, D>, Eigen::Aligned64>;

  Embedding(ParameterArena<S>& arena, const std::string& name) : Embedding(arena.take(name + ".weight", {Num, D}), name) {}

  // PyTorch's default: N(0, 1).
  void init_default(Rng& rng) {
    for (int i = 0; i < weight.size(); ++i) weight.data()[i] = S(rng.normal());
  }

  // indices: n values in [0, Num)  →  y: n × D. An index out of range is the caller's data
  // (a timestep past the table), so it throws gcrl::Error naming the table.
  void forward(std::span<const int> indices, Rows<S, D>& y) const {
    const auto n = static_cast<Eigen::Index>(indices.size());
    y.resize(n, D);
    for (Eigen::Index r = 0; r < n; ++r) y.row(r) = weight.row(checked(indices[std::size_t(r)]));
  }

  // indices as in forward, dy: n × D  →  weight_grad.row(indices[r]) += dy.row(r).
  void backward(std::span<const int> indices, const Rows<S, D>& dy) {
    assert(dy.rows() == static_cast<Eigen::Index>(indices.size()));
    for (Eigen::Index r = 0; r < dy.rows(); ++r) weight_grad.row(checked(indices[std::size_t(r)])) += dy.row(r);
  }

  const std::string& name() const { return name_; }

  Table weight;
  Table weight_grad;

 private:
  Embedding(typename ParameterArena<S>::Slice w, const std::string& name)
      : weight(w.value), weight_grad(w.grad), name_(name + ".weight") {}

  int checked(int index) const {
    if (index < 0 || index >= Num)
      throw Error("embedding '" + name_ + "': index " + std::to_string(index) + " outside [0, " +
                  std::to_string(Num) + ")");
    return index;
  }

  std::string name_;
};

}  // namespace gcrl::nn
