// GoalDisplacementModel: a goal-conditioned dynamics model for continuous latents, the
// regression twin of GoalDynamicsModel (goal_dynamics_model.hpp). From InDim numbers, the
// latent z_t and the goal g, scaled by input_scale, an MLP InDim → 128 → ReLU → 64 → ReLU →
// OutDim predicts the step z_{t+1} − z_t divided by step_scale, so that both ends of the
// network see numbers of order one; the loss is the mean squared error on that scaled step.
// P(z_t, g) = z_t + step_scale · MLP(input_scale · (z_t, g)). Tensors "model.{0,2,4}.{weight,bias}".
#pragma once

#include <cassert>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/losses.hpp"
#include "gcrl/nn/mlp.hpp"

namespace gcrl::nn {

template <class S, int InDim, int OutDim>
class GoalDisplacementModel {
 public:
  using Scalar = S;
  static constexpr int in_dim = InDim;
  static constexpr int out_dim = OutDim;
  using Net = Mlp<S, ReLU, InDim, 128, 64, OutDim>;
  static constexpr std::size_t arena_size = Net::arena_size;

  GoalDisplacementModel(Rng& rng, double input_scale, double step_scale)
      : arena_(arena_size), net_(arena_, "model"), input_scale_(input_scale), step_scale_(step_scale) {
    net_.init_default(rng);
  }

  ParameterArena<S>& parameters() { return arena_; }
  const ParameterArena<S>& parameters() const { return arena_; }
  double input_scale() const { return input_scale_; }
  double step_scale() const { return step_scale_; }

  // inputs: B × InDim (unscaled), steps: B × OutDim, z_{t+1} − z_t (unscaled) → the mean squared
  // error on the scaled steps. Accumulates the parameter gradients.
  double accumulate_gradients(const Rows<S, InDim>& inputs, const Rows<S, OutDim>& steps) {
    assert(inputs.rows() == steps.rows());
    scaled_ = inputs * S(input_scale_);
    targets_ = steps * S(1.0 / step_scale_);
    const auto& prediction = net_.forward(scaled_, ws_);
    const double loss = double(mean_squared_error(prediction, targets_, ws_.output_gradient()));
    net_.backward(scaled_, ws_, nullptr);
    return loss;
  }

  // The predicted step z_{t+1} − z_t (unscaled).
  Vec<double, OutDim> predict_step(const Vec<double, InDim>& input) const {
    single_.resize(1, InDim);
    for (int i = 0; i < InDim; ++i) single_(0, i) = S(input[i] * input_scale_);
    const auto& prediction = net_.forward(single_, single_ws_);
    return (prediction.row(0).transpose().template cast<double>() * step_scale_).eval();
  }

 private:
  ParameterArena<S> arena_;
  Net net_;
  double input_scale_;
  double step_scale_;
  Rows<S, InDim> scaled_;
  Rows<S, OutDim> targets_;
  typename Net::Workspace ws_;
  mutable Rows<S, InDim> single_;
  mutable typename Net::Workspace single_ws_;
};

}  // namespace gcrl::nn
