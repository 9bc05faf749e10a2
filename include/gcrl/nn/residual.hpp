// A residual connection with dropout on the branch, y = x + dropout(f), as every transformer
// block writes it (torch's dropout1/dropout2/dropout3), in one pass (hash_dropout.hpp: the
// mask is regenerated in the backward, not stored). In evaluation mode, or with p = 0, the
// backward hands the upstream gradient through untouched (no copy).
#pragma once

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/hash_dropout.hpp"

namespace gcrl::nn {

template <class S, int D>
class ResidualDropout {
 public:
  struct Workspace {
    HashDropout::Mask mask;
    Rows<S, D> d_branch;  // backward, training only: dropout'(dy)
  };

  explicit ResidualDropout(double probability, Rng rng = Rng(0)) : dropout_(probability, rng) {}

  void set_training(bool training) { dropout_.set_training(training); }
  bool training() const { return dropout_.training(); }
  Rng& rng() { return dropout_.rng(); }

  // x, f: B × D  →  y = x + dropout(f): B × D (y may alias x, not f)
  void forward(const Rows<S, D>& x, const Rows<S, D>& f, Rows<S, D>& y, Workspace& ws) {
    assert(f.rows() == x.rows() && &y != &f);
    ws.mask = dropout_.draw();
    if (!ws.mask.active) {
      if (&y == &x) {
        y += f;
      } else {
        y = x + f;
      }
      return;
    }
    if (&y != &x) y = x;
    dropout_.apply<true>(ws.mask, f.data(), y.data(), std::size_t(f.size()));
  }

  // dy: B × D  →  dLoss/df: dy itself when the forward dropped nothing, else ws.d_branch.
  const Rows<S, D>& backward(const Rows<S, D>& dy, Workspace& ws) const {
    if (!ws.mask.active) return dy;
    ws.d_branch.resize(dy.rows(), D);
    dropout_.apply<false>(ws.mask, dy.data(), ws.d_branch.data(), std::size_t(dy.size()));
    return ws.d_branch;
  }

 private:
  HashDropout dropout_;
};

}  // namespace gcrl::nn
