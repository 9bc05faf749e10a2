// GoalDynamicsModel: the report's goal-conditioned dynamics model P(z_t, g) = ẑ_{t+1}
// ("RewardEngine", SPEC.md Arc 3; reference §4.2). It reads InDim numbers (for the gridworld
// (x, y, goal x, goal y)), scales them by input_scale (1/10 in the reference), and an MLP
// InDim → 128 → ReLU → 128→64 → ReLU → 64→Heads·Classes gives Heads independent Classes-way
// classifications (for the gridworld two 10-way heads: the next x and the next y). The loss
// is the sum over heads of the batch-mean cross-entropy. Tensors: "model.{0,2,4}.{weight,bias}".
#pragma once

#include <array>
#include <cassert>
#include <cmath>
#include <span>

#include "gcrl/core/categorical.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/mlp.hpp"

namespace gcrl::nn {

template <class S, int InDim, int Heads, int Classes>
class GoalDynamicsModel {
 public:
  using Scalar = S;
  static constexpr int in_dim = InDim;
  static constexpr int num_heads = Heads;
  static constexpr int num_classes = Classes;
  using Net = Mlp<S, ReLU, InDim, 128, 64, Heads * Classes>;
  static constexpr std::size_t arena_size = Net::arena_size;
  using Prediction = std::array<int, Heads>;

  GoalDynamicsModel(Rng& rng, double input_scale) : arena_(arena_size), net_(arena_, "model"), scale_(input_scale) {
    net_.init_default(rng);
  }

  ParameterArena<S>& parameters() { return arena_; }
  const ParameterArena<S>& parameters() const { return arena_; }
  double input_scale() const { return scale_; }

  // inputs: B × InDim (unscaled), targets: B·Heads class indices, row by row  →  Σ_heads mean CE.
  // Accumulates the parameter gradients.
  double accumulate_gradients(const Rows<S, InDim>& inputs, std::span<const int> targets) {
    const auto batch = inputs.rows();
    assert(targets.size() == std::size_t(batch) * Heads);
    scaled_ = inputs * S(scale_);
    const auto& logits = net_.forward(scaled_, ws_);
    auto& dlogits = ws_.output_gradient();
    dlogits.resize(batch, Heads * Classes);
    double total = 0.0;
    const double inv = 1.0 / double(batch);
    for (Eigen::Index r = 0; r < batch; ++r) {
      for (int h = 0; h < Heads; ++h) {
        const int target = targets[std::size_t(r) * Heads + std::size_t(h)];
        assert(target >= 0 && target < Classes);
        const auto head = logits.row(r).template segment<Classes>(h * Classes);
        const double max_logit = double(head.maxCoeff());
        double sum = 0.0;
        for (int c = 0; c < Classes; ++c) sum += std::exp(double(head(c)) - max_logit);
        total += (std::log(sum) + max_logit - double(head(target))) * inv;
        for (int c = 0; c < Classes; ++c)
          dlogits(r, h * Classes + c) =
              S((std::exp(double(head(c)) - max_logit) / sum - (c == target ? 1.0 : 0.0)) * inv);
      }
    }
    net_.backward(scaled_, ws_, nullptr);
    return total;
  }

  // The most likely class of each head.
  Prediction predict(const Vec<double, InDim>& input) const {
    single_.resize(1, InDim);
    for (int i = 0; i < InDim; ++i) single_(0, i) = S(input[i] * scale_);
    const auto& logits = net_.forward(single_, single_ws_);
    Prediction prediction;
    for (int h = 0; h < Heads; ++h) prediction[std::size_t(h)] = argmax(logits.row(0).template segment<Classes>(h * Classes));
    return prediction;
  }

 private:
  ParameterArena<S> arena_;
  Net net_;
  double scale_;
  Rows<S, InDim> scaled_;
  typename Net::Workspace ws_;
  mutable Rows<S, InDim> single_;
  mutable typename Net::Workspace single_ws_;
};

}  // namespace gcrl::nn
