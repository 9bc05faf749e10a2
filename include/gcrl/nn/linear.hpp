// Linear layer y = x·Wᵀ + b, with W stored Out × In as PyTorch stores it, so weights
// move between gcrl and PyTorch unchanged (names "<name>.weight", "<name>.bias").
#pragma once

#include <cmath>
#include <string>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/gemm.hpp"

namespace gcrl::nn {

template <class S, int In, int Out>
class Linear {
 public:
  static constexpr int in_features = In;
  static constexpr int out_features = Out;
  static constexpr std::size_t arena_size =
      ParameterArena<S>::footprint(std::size_t(In) * Out) + ParameterArena<S>::footprint(Out);

  using Weight = Eigen::Map<Fixed<S, Out, In>, Eigen::Aligned64>;
  using Bias = Eigen::Map<RowVec<S, Out>, Eigen::Aligned64>;

  // Braces: the weight is carved before the bias (a braced list evaluates left to right).
  Linear(ParameterArena<S>& arena, const std::string& name)
      : Linear{arena.take(name + ".weight", {Out, In}), arena.take(name + ".bias", {Out})} {}

  // PyTorch's default: W and b uniform in ±1/sqrt(In).
  void init_default(Rng& rng) {
    const double bound = 1.0 / std::sqrt(double(In));
    for (int i = 0; i < weight.size(); ++i) weight.data()[i] = S(rng.uniform(-bound, bound));
    for (int i = 0; i < bias.size(); ++i) bias[i] = S(rng.uniform(-bound, bound));
  }

  // x: B × In  →  y: B × Out
  void forward(const Rows<S, In>& x, Rows<S, Out>& y) const {
    const auto batch = static_cast<int>(x.rows());
    y.resize(batch, Out);
    for (int r = 0; r < batch; ++r) y.row(r) = bias;
    gemm<S>(Trans::No, Trans::Yes, batch, Out, In, S(1), x.data(), In, weight.data(), In, S(1), y.data(), Out);
  }

  // x: B × In, dy: B × Out  →  dx: B × In (skipped when null); dW += dyᵀ·x, db += Σ_rows dy.
  void backward(const Rows<S, In>& x, const Rows<S, Out>& dy, Rows<S, In>* dx) {
    const auto batch = static_cast<int>(x.rows());
    gemm<S>(Trans::Yes, Trans::No, Out, In, batch, S(1), dy.data(), Out, x.data(), In, S(1), weight_grad.data(),
            In);
    // The running sum lives in registers: adding each row straight into the arena would store
    // and reload bias_grad every row (it might alias dy), a chain of store-to-load latencies.
    // Same order of additions, so the same rounding.
    RowVec<S, Out> sum = bias_grad;
    for (int r = 0; r < batch; ++r) sum += dy.row(r);
    bias_grad = sum;
    if (dx) {
      dx->resize(batch, In);
      gemm<S>(Trans::No, Trans::No, batch, In, Out, S(1), dy.data(), Out, weight.data(), In, S(0), dx->data(), In);
    }
  }

  Weight weight;
  Weight weight_grad;
  Bias bias;
  Bias bias_grad;

 private:
  Linear(typename ParameterArena<S>::Slice w, typename ParameterArena<S>::Slice b)
      : weight(w.value), weight_grad(w.grad), bias(b.value), bias_grad(b.grad) {}
};

}  // namespace gcrl::nn
