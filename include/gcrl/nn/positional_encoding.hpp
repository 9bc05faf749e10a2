// Positional encodings of a token sequence, a compile-time choice:
//   Positional::None        nothing is added (the report's final "noPos" model, §2.1 step 2);
//   Positional::Sinusoidal  PE[t, 2i] = sin(t / 10000^(2i/D)), PE[t, 2i+1] = cos(t / 10000^(2i/D))
//                           ("Attention is all you need" §3.5, as the PyTorch tutorials build it);
//   Positional::Learned     a learned table "<name>.weight" [MaxLen × D] (an nn.Embedding).
// Rows are batch-major (row b·T + t is token t of sequence b); forward adds PE[t] in place
// and backward accumulates the table's gradient (only the learned one has parameters).
// Every choice has the same members, so a block is written once for all three:
//   PositionalEncoding<Positional::Learned, S, 50, 8> pe(arena, "pos_emb");
#pragma once

#include <cassert>
#include <cmath>
#include <string>

#include "gcrl/core/error.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/embedding.hpp"

namespace gcrl::nn {

enum class Positional { None, Sinusoidal, Learned };

namespace detail {
inline void check_sequence_length(int length, int max_length) {
  if (length > max_length)
    throw Error("positional encoding: sequence of " + std::to_string(length) + " tokens, table of " +
                std::to_string(max_length));
}
}  // namespace detail

template <class S, int MaxLen, int D>
class NoPositionalEncoding {
 public:
  static constexpr Positional kind = Positional::None;
  static constexpr std::size_t arena_size = 0;
  NoPositionalEncoding(ParameterArena<S>&, const std::string&) {}
  void init_default(Rng&) {}
  // x: (batch·T) × D, unchanged.
  void forward(Rows<S, D>&, int) const {}
  void backward(const Rows<S, D>&, int) {}
};

template <class S, int MaxLen, int D>
class SinusoidalPositionalEncoding {
 public:
  static constexpr Positional kind = Positional::Sinusoidal;
  static constexpr std::size_t arena_size = 0;

  SinusoidalPositionalEncoding(ParameterArena<S>&, const std::string&) : table_(MaxLen, D) {
    for (int t = 0; t < MaxLen; ++t) {
      for (int i = 0; i < D; i += 2) {
        const double angle = t * std::exp(-std::log(10000.0) * i / D);
        table_(t, i) = S(std::sin(angle));
        if (i + 1 < D) table_(t, i + 1) = S(std::cos(angle));
      }
    }
  }
  void init_default(Rng&) {}

  // x: (batch·T) × D, row b·T + t += PE[t]; T = x.rows() / batch.
  void forward(Rows<S, D>& x, int batch) const {
    const int length = static_cast<int>(x.rows()) / batch;
    assert(length * batch == x.rows());
    detail::check_sequence_length(length, MaxLen);
    for (int b = 0; b < batch; ++b) x.middleRows(Eigen::Index(b) * length, length) += table_.topRows(length);
  }
  void backward(const Rows<S, D>&, int) {}

  const Rows<S, D>& table() const { return table_; }

 private:
  Rows<S, D> table_;
};

template <class S, int MaxLen, int D>
class LearnedPositionalEncoding {
 public:
  static constexpr Positional kind = Positional::Learned;
  static constexpr std::size_t arena_size = Embedding<S, MaxLen, D>::arena_size;

  LearnedPositionalEncoding(ParameterArena<S>& arena, const std::string& name) : table(arena, name) {}
  void init_default(Rng& rng) { table.init_default(rng); }

  void forward(Rows<S, D>& x, int batch) const {
    const int length = static_cast<int>(x.rows()) / batch;
    assert(length * batch == x.rows());
    detail::check_sequence_length(length, MaxLen);
    for (int b = 0; b < batch; ++b) x.middleRows(Eigen::Index(b) * length, length) += table.weight.topRows(length);
  }
  // dx: (batch·T) × D, the gradient w.r.t. the encoded x: table_grad[t] += Σ_b dx[b·T + t].
  void backward(const Rows<S, D>& dx, int batch) {
    const int length = static_cast<int>(dx.rows()) / batch;
    for (int b = 0; b < batch; ++b) table.weight_grad.topRows(length) += dx.middleRows(Eigen::Index(b) * length, length);
  }

  Embedding<S, MaxLen, D> table;
};

namespace detail {
template <Positional P, class S, int MaxLen, int D>
struct PositionalEncodingSelect;
template <class S, int MaxLen, int D>
struct PositionalEncodingSelect<Positional::None, S, MaxLen, D> {
  using type = NoPositionalEncoding<S, MaxLen, D>;
};
template <class S, int MaxLen, int D>
struct PositionalEncodingSelect<Positional::Sinusoidal, S, MaxLen, D> {
  using type = SinusoidalPositionalEncoding<S, MaxLen, D>;
};
template <class S, int MaxLen, int D>
struct PositionalEncodingSelect<Positional::Learned, S, MaxLen, D> {
  using type = LearnedPositionalEncoding<S, MaxLen, D>;
};
}  // namespace detail

template <Positional P, class S, int MaxLen, int D>
using PositionalEncoding = typename detail::PositionalEncodingSelect<P, S, MaxLen, D>::type;

}  // namespace gcrl::nn
