// Element-wise activations. Each backward needs only the forward's output, so the
// forward may run in place (y aliasing x) and a network keeps one buffer per layer.
#pragma once

#include <cmath>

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

template <class A>
concept Activation = requires {
  { A::name } -> std::convertible_to<const char*>;
};

}  // namespace gcrl::nn
