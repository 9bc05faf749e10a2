// The goal-fusion concept: how a goal vector (one per sequence) is mixed into every token of
// that sequence before the encoder. The report's variants all share this call shape, so a
// policy picks one at compile time: NoFusion ("Base": the goal only sits in its own slot),
// ConcatFusion (concat_fusion.hpp), Film (film.hpp, residual FiLM, eq. 24) and the gated
// fusion (cross-attention + gate).
//
// Layout: tokens are (B·T) × D, batch-major (row b·T + t is step t of sequence b), the goal is
// B × G; batch B and steps T are runtime. forward stores what backward needs in the workspace
// (sized once per batch shape, then reused); backward writes d tokens and d goal (each skipped
// when null) and accumulates the parameter gradients. Outputs never alias inputs.
#pragma once

#include <cassert>
#include <concepts>
#include <cstddef>
#include <string>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl::nn {

template <class F>
concept GoalFusion =
    requires {
      typename F::Scalar;
      typename F::Workspace;
      { F::d_model } -> std::convertible_to<int>;
      { F::goal_dim } -> std::convertible_to<int>;
      { F::arena_size } -> std::convertible_to<std::size_t>;
    } &&
    std::constructible_from<F, ParameterArena<typename F::Scalar>&, const std::string&> &&
    requires(F& fusion, const F& const_fusion, const Rows<typename F::Scalar, F::d_model>& tokens,
             const Rows<typename F::Scalar, F::goal_dim>& goal, Rows<typename F::Scalar, F::d_model>& out,
             typename F::Workspace& ws, Rows<typename F::Scalar, F::d_model>* dtokens,
             Rows<typename F::Scalar, F::goal_dim>* dgoal, Rng& rng, int batch, int steps) {
      fusion.init_default(rng);
      const_fusion.forward(tokens, goal, batch, steps, out, ws);
      fusion.backward(tokens, goal, tokens, ws, dtokens, dgoal);
    };

// "Base": tokens pass unchanged; the goal reaches the model only through its own token slot.
template <class S, int D, int G = D>
class NoFusion {
 public:
  using Scalar = S;
  static constexpr int d_model = D;
  static constexpr int goal_dim = G;
  static constexpr std::size_t arena_size = 0;
  struct Workspace {};

  NoFusion(ParameterArena<S>& /*arena*/, const std::string& /*name*/) {}
  void init_default(Rng& /*rng*/) {}

  // tokens: (B·T) × D, goal: B × G  →  out = tokens
  void forward(const Rows<S, D>& tokens, const Rows<S, G>& goal, int batch, int steps, Rows<S, D>& out,
               Workspace& /*ws*/) const {
    assert(tokens.rows() == Eigen::Index(batch) * steps && goal.rows() == batch);
    (void)goal, (void)batch, (void)steps;
    out = tokens;
  }
  // dout: (B·T) × D  →  dtokens = dout, dgoal = 0
  void backward(const Rows<S, D>& /*tokens*/, const Rows<S, G>& goal, const Rows<S, D>& dout, Workspace& /*ws*/,
                Rows<S, D>* dtokens, Rows<S, G>* dgoal) {
    if (dtokens) *dtokens = dout;
    if (dgoal) dgoal->setZero(goal.rows(), G);
  }
};

}  // namespace gcrl::nn
