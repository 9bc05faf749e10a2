// Element-wise activations. ReLU's and Tanh's backward need only the forward's output, so
// the forward may run in place (y aliasing x) and a network keeps one buffer per layer;
// GELU's needs the input (it says so with backward_reads_input).
#pragma once

#include <cmath>

#include <unsupported/Eigen/SpecialFunctions>  // Array::erf (vectorised for float)

#include "gcrl/core/tensor.hpp"

namespace gcrl::nn {

struct ReLU {
  static constexpr const char* name = "relu";
  // x → y = max(x, 0)   (y may alias x)
  template <class S, int D>
  static void forward(const Rows<S, D>& x, Rows<S, D>& y) {
    y.resize(x.rows(), D);
    y.array() = x.array().max(S(0));
  }
  // y = forward output, dy → dx = dy ⊙ [y > 0]   (dx may alias dy)
  template <class S, int D>
  static void backward(const Rows<S, D>& y, const Rows<S, D>& dy, Rows<S, D>& dx) {
    dx.resize(y.rows(), D);
    // A plain loop: Eigen 3.4's select() gives wrong lanes for double with AVX-512 here.
    const S* out = y.data();
    const S* upstream = dy.data();
    S* result = dx.data();
    for (Eigen::Index i = 0, n = y.size(); i < n; ++i) result[i] = out[i] > S(0) ? upstream[i] : S(0);
  }
};

struct Tanh {
  static constexpr const char* name = "tanh";
  template <class S, int D>
  static void forward(const Rows<S, D>& x, Rows<S, D>& y) {
    y.resize(x.rows(), D);
    y.array() = x.array().tanh();
  }
  // dx = dy ⊙ (1 − y²)
  template <class S, int D>
  static void backward(const Rows<S, D>& y, const Rows<S, D>& dy, Rows<S, D>& dx) {
    dx.resize(y.rows(), D);
    dx.array() = dy.array() * (S(1) - y.array().square());
  }
};

// GELU, the exact form x·Φ(x) = x/2·(1 + erf(x/√2)) (PyTorch's nn.GELU default).
// GELU is not invertible, so unlike ReLU and Tanh its backward reads the forward's
// *input*, and it cannot run in place inside a network that keeps only outputs (Mlp).
struct GELU {
  static constexpr const char* name = "gelu";
  static constexpr bool backward_reads_input = true;
  // x → y = x·Φ(x)   (y may alias x)
  template <class S, int D>
  static void forward(const Rows<S, D>& x, Rows<S, D>& y) {
    y.resize(x.rows(), D);
    y.array() = x.array() * (S(0.5) + S(0.5) * (x.array() * S(0.70710678118654752440)).erf());
  }
  // x = forward input, dy → dx = dy ⊙ (Φ(x) + x·φ(x))   (dx may alias dy)
  template <class S, int D>
  static void backward(const Rows<S, D>& x, const Rows<S, D>& dy, Rows<S, D>& dx) {
    dx.resize(x.rows(), D);
    const auto cdf = S(0.5) + S(0.5) * (x.array() * S(0.70710678118654752440)).erf();
    const auto pdf = (x.array().square() * S(-0.5)).exp() * S(0.39894228040143267794);
    dx.array() = dy.array() * (cdf + x.array() * pdf);
  }
};

// GELU's tanh approximation, x/2·(1 + tanh(√(2/π)(x + 0.044715x³))): GPT-2's, and PyTorch's
// nn.GELU(approximate="tanh"). Like GELU, its backward reads the forward's input.
struct GELUTanh {
  static constexpr const char* name = "gelu_tanh";
  static constexpr bool backward_reads_input = true;
  static constexpr double sqrt_2_over_pi = 0.79788456080286535588;
  static constexpr double cubic = 0.044715;
  // x → y   (y may alias x)
  template <class S, int D>
  static void forward(const Rows<S, D>& x, Rows<S, D>& y) {
    y.resize(x.rows(), D);
    const auto inner = S(sqrt_2_over_pi) * (x.array() + S(cubic) * x.array().cube());
    y.array() = S(0.5) * x.array() * (S(1) + inner.tanh());
  }
  // x = forward input, dy → dx = dy ⊙ (½(1 + t) + ½x(1 − t²)·√(2/π)(1 + 3·0.044715x²))   (dx may alias dy)
  template <class S, int D>
  static void backward(const Rows<S, D>& x, const Rows<S, D>& dy, Rows<S, D>& dx) {
    dx.resize(x.rows(), D);
    for (Eigen::Index r = 0; r < x.rows(); ++r) {  // a row at a time: t on the stack, no allocation
      const auto in = x.row(r).array();
      const Eigen::Array<S, 1, D> t = (S(sqrt_2_over_pi) * (in + S(cubic) * in.cube())).tanh();
      dx.row(r).array() = dy.row(r).array() * (S(0.5) * (S(1) + t) + S(0.5) * in * (S(1) - t.square()) *
                                                                         S(sqrt_2_over_pi) *
                                                                         (S(1) + S(3 * cubic) * in.square()));
    }
  }
};

template <class A>
concept Activation = requires {
  { A::name } -> std::convertible_to<const char*>;
};

}  // namespace gcrl::nn
