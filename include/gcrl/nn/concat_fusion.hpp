// Concatenation goal conditioning: the sequence's goal vector is concatenated feature-wise to
// each of its tokens and projected back to the model width,
//   F' = W·[F ; g] + b = W_F·F + (W_g·g + b),   W: D × (D + G) as PyTorch stores Linear(D+G → D).
// The report's code has the concatenation only as a comment and leaves the width open; the
// projection back to d_model is this library's choice (the width the encoder expects). The
// goal half W_g·g + b is computed once per sequence and broadcast over its T tokens, so the
// cost is that of a D × D product per token. Tensors: "<name>.proj.{weight,bias}".
// Call shape: goal_fusion.hpp.
#pragma once

#include <cassert>
#include <string>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/nn/linear.hpp"

namespace gcrl::nn {

template <class S, int D, int G = D>
class ConcatFusion {
 public:
  using Scalar = S;
  static constexpr int d_model = D;
  static constexpr int goal_dim = G;
  using Projection = Linear<S, D + G, D>;
  static constexpr std::size_t arena_size = Projection::arena_size;

  struct Workspace {
    Rows<S, D> goal_projection;           // B × D: W_g·g + b per sequence
    Rows<S, D> goal_projection_gradient;  // B × D: Σ_t dout
    int batch = 0;
    int steps = 0;
  };

  ConcatFusion(ParameterArena<S>& arena, const std::string& name) : projection(arena, name + ".proj") {}

  void init_default(Rng& rng) { projection.init_default(rng); }

  // tokens: (B·T) × D (row b·T + t), goal: B × G  →  out: (B·T) × D
  void forward(const Rows<S, D>& tokens, const Rows<S, G>& goal, int batch, int steps, Rows<S, D>& out,
               Workspace& ws) const {
    assert(tokens.rows() == Eigen::Index(batch) * steps && goal.rows() == batch);
    assert(&out != &tokens);
    ws.batch = batch;
    ws.steps = steps;
    const S* weight = projection.weight.data();  // row o: [W_F row o (D) | W_g row o (G)]
    auto& goal_part = ws.goal_projection;
    goal_part.resize(batch, D);
    for (int b = 0; b < batch; ++b) goal_part.row(b) = projection.bias;
    gemm<S>(Trans::No, Trans::Yes, batch, D, G, S(1), goal.data(), G, weight + D, D + G, S(1), goal_part.data(), D);
    const int rows = batch * steps;
    out.resize(rows, D);
    gemm<S>(Trans::No, Trans::Yes, rows, D, D, S(1), tokens.data(), D, weight, D + G, S(0), out.data(), D);
    for (int b = 0; b < batch; ++b)
      for (Eigen::Index r = Eigen::Index(b) * steps, end = r + steps; r < end; ++r) out.row(r) += goal_part.row(b);
  }

  // dout: (B·T) × D  →  dtokens: (B·T) × D = dout·W_F, dgoal: B × G = (Σ_t dout)·W_g (each
  // skipped when null); dW_F += doutᵀ·F, dW_g += (Σ_t dout)ᵀ·g, db += Σ dout.
  void backward(const Rows<S, D>& tokens, const Rows<S, G>& goal, const Rows<S, D>& dout, Workspace& ws,
                Rows<S, D>* dtokens, Rows<S, G>* dgoal) {
    const int batch = ws.batch, steps = ws.steps, rows = batch * steps;
    assert(dout.rows() == rows && tokens.rows() == rows && goal.rows() == batch);
    const S* weight = projection.weight.data();
    S* weight_grad = projection.weight_grad.data();
    auto& goal_grad = ws.goal_projection_gradient;
    goal_grad.resize(batch, D);
    for (int b = 0; b < batch; ++b) {
      goal_grad.row(b).setZero();
      for (Eigen::Index r = Eigen::Index(b) * steps, end = r + steps; r < end; ++r) goal_grad.row(b) += dout.row(r);
      projection.bias_grad += goal_grad.row(b);
    }
    gemm<S>(Trans::Yes, Trans::No, D, D, rows, S(1), dout.data(), D, tokens.data(), D, S(1), weight_grad, D + G);
    gemm<S>(Trans::Yes, Trans::No, D, G, batch, S(1), goal_grad.data(), D, goal.data(), G, S(1), weight_grad + D,
            D + G);
    if (dtokens) {
      dtokens->resize(rows, D);
      gemm<S>(Trans::No, Trans::No, rows, D, D, S(1), dout.data(), D, weight, D + G, S(0), dtokens->data(), D);
    }
    if (dgoal) {
      dgoal->resize(batch, G);
      gemm<S>(Trans::No, Trans::No, batch, G, D, S(1), goal_grad.data(), D, weight + D, D + G, S(0), dgoal->data(),
              G);
    }
  }

  Projection projection;
};

}  // namespace gcrl::nn
