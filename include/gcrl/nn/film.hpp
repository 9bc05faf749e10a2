// Residual FiLM goal conditioning (Perez et al. 2018; the report's eq. 24):
//   F' = γ ⊙ F + β + F,   (γ, β) = MLP(g),
// with one goal vector g per sequence broadcast over that sequence's T tokens. As in the
// report's code (gcsl/algo/traj_idm_dec.py, class FiLM) the MLP is
// Linear(G→128) → ReLU → Linear(128→128) → ReLU → Linear(128→2D), γ its first D outputs and β
// the last D; its tensors are "<name>.net.{0,2,4}.{weight,bias}" as in that module's state_dict.
// The residual makes a zero MLP output the identity. Call shape: goal_fusion.hpp.
#pragma once

#include <cassert>
#include <string>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/mlp.hpp"

namespace gcrl::nn {

template <class S, int D, int G = D, int Hidden = 128>
class Film {
 public:
  using Scalar = S;
  static constexpr int d_model = D;
  static constexpr int goal_dim = G;
  using Generator = Mlp<S, ReLU, G, Hidden, Hidden, 2 * D>;
  static constexpr std::size_t arena_size = Generator::arena_size;

  struct Workspace {
    typename Generator::Workspace generator;  // output(): B × 2D = [γ | β] per sequence
    int batch = 0;
    int steps = 0;
  };

  Film(ParameterArena<S>& arena, const std::string& name) : generator(arena, name + ".net") {}

  void init_default(Rng& rng) { generator.init_default(rng); }

  // tokens: (B·T) × D (row b·T + t), goal: B × G  →  out: (B·T) × D
  void forward(const Rows<S, D>& tokens, const Rows<S, G>& goal, int batch, int steps, Rows<S, D>& out,
               Workspace& ws) const {
    assert(tokens.rows() == Eigen::Index(batch) * steps && goal.rows() == batch);
    assert(&out != &tokens && "backward needs the input tokens");
    ws.batch = batch;
    ws.steps = steps;
    const auto& gamma_beta = generator.forward(goal, ws.generator);
    out.resize(tokens.rows(), D);
    for (int b = 0; b < batch; ++b) {
      const auto gamma = gamma_beta.row(b).template head<D>();
      const auto beta = gamma_beta.row(b).template tail<D>();
      for (Eigen::Index r = Eigen::Index(b) * steps, end = r + steps; r < end; ++r)
        out.row(r) = gamma.cwiseProduct(tokens.row(r)) + beta + tokens.row(r);
    }
  }

  // dout: (B·T) × D  →  dtokens: (B·T) × D = dout ⊙ (γ + 1), dgoal: B × G (each skipped when
  // null); accumulates the MLP's gradients from dγ = Σ_t dout ⊙ F, dβ = Σ_t dout.
  void backward(const Rows<S, D>& tokens, const Rows<S, G>& goal, const Rows<S, D>& dout, Workspace& ws,
                Rows<S, D>* dtokens, Rows<S, G>* dgoal) {
    const int batch = ws.batch, steps = ws.steps;
    assert(dout.rows() == Eigen::Index(batch) * steps && tokens.rows() == dout.rows());
    const auto& gamma_beta = ws.generator.output();
    auto& dgamma_beta = ws.generator.output_gradient();
    dgamma_beta.resize(batch, 2 * D);
    if (dtokens) dtokens->resize(dout.rows(), D);
    for (int b = 0; b < batch; ++b) {
      auto dgamma = dgamma_beta.row(b).template head<D>();
      auto dbeta = dgamma_beta.row(b).template tail<D>();
      dgamma.setZero();
      dbeta.setZero();
      const auto gamma = gamma_beta.row(b).template head<D>();
      for (Eigen::Index r = Eigen::Index(b) * steps, end = r + steps; r < end; ++r) {
        dgamma += dout.row(r).cwiseProduct(tokens.row(r));
        dbeta += dout.row(r);
        if (dtokens) dtokens->row(r) = dout.row(r).cwiseProduct(gamma) + dout.row(r);
      }
    }
    generator.backward(goal, ws.generator, dgoal);
  }

  Generator generator;
};

}  // namespace gcrl::nn
