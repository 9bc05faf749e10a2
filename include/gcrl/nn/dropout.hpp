// Dropout (Srivastava et al. 2014) with inverted scaling, as nn.Dropout: in training each
// element is kept with probability 1 − p and scaled by 1/(1 − p), so evaluation (where
// the layer is the identity) needs no rescaling. The layer owns its random stream (a
// gcrl::Rng, seeded or split from the model's), so a run is reproducible and the stream
// can be checkpointed through rng(). The forward keeps its mask (0 or 1/(1 − p) per
// element) in the workspace for the backward, and apply() reuses a mask, which is how a
// test checks gradients through a fixed mask.
#pragma once

#include <cassert>
#include <cstdint>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl::nn {

template <class S, int D>
class Dropout {
 public:
  struct Workspace {
    Rows<S, D> mask;      // B × D: 0 (dropped) or 1/(1 − p) (kept); unused when inactive
    bool active = false;  // false: the last forward was the identity
  };

  explicit Dropout(double probability, Rng rng = Rng(0)) : probability_(probability), rng_(rng) {
    assert(probability >= 0.0 && probability <= 1.0);
  }

  void set_training(bool training) { training_ = training; }
  bool training() const { return training_; }
  double probability() const { return probability_; }
  Rng& rng() { return rng_; }

  // x: B × D → y: B × D (y may alias x). Training with p > 0 draws a new mask.
  void forward(const Rows<S, D>& x, Rows<S, D>& y, Workspace& ws) {
    ws.active = training_ && probability_ > 0.0;
    if (!ws.active) {
      if (&y != &x) y = x;
      return;
    }
    draw_mask(x.rows(), ws.mask);
    apply(x, ws, y);
  }

  // y = x ⊙ mask with the workspace's mask (the identity when inactive); y may alias x.
  static void apply(const Rows<S, D>& x, const Workspace& ws, Rows<S, D>& y) {
    if (!ws.active) {
      if (&y != &x) y = x;
      return;
    }
    assert(ws.mask.rows() == x.rows());
    y.resize(x.rows(), D);
    y.array() = x.array() * ws.mask.array();
  }

  // dy → dx = dy ⊙ mask (dx may alias dy).
  static void backward(const Rows<S, D>& dy, const Workspace& ws, Rows<S, D>& dx) { apply(dy, ws, dx); }

 private:
  // Keep an element when a 32-bit draw is ≥ p·2³², two draws per 64-bit word.
  void draw_mask(Eigen::Index rows, Rows<S, D>& mask) {
    mask.resize(rows, D);
    S* out = mask.data();
    const Eigen::Index n = mask.size();
    if (probability_ >= 1.0) {
      for (Eigen::Index i = 0; i < n; ++i) out[i] = S(0);
      return;
    }
    const auto threshold = static_cast<std::uint64_t>(probability_ * 4294967296.0 + 0.5);
    const S scale = S(1.0 / (1.0 - probability_));
    Eigen::Index i = 0;
    for (; i + 1 < n; i += 2) {
      const std::uint64_t bits = rng_();
      out[i] = (bits & 0xFFFFFFFFu) >= threshold ? scale : S(0);
      out[i + 1] = (bits >> 32) >= threshold ? scale : S(0);
    }
    if (i < n) out[i] = (rng_() & 0xFFFFFFFFu) >= threshold ? scale : S(0);
  }

  double probability_;
  Rng rng_;
  bool training_ = true;
};

}  // namespace gcrl::nn
