// Adam and AdamW over a whole parameter arena: one loop over one span (Kingma & Ba 2015;
// Loshchilov & Hutter 2019 for AdamW's decoupled weight decay). Both follow PyTorch's
// torch.optim.Adam / AdamW update, bias correction included, so a step matches PyTorch's.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "gcrl/core/error.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/nn/thread_pool.hpp"

namespace gcrl::nn {

struct AdamConfig {
  double learning_rate = 1e-3;
  double beta1 = 0.9;
  double beta2 = 0.999;
  double epsilon = 1e-8;
  // Adam: L2 penalty added to the gradient. AdamW: decoupled decay, p ← p·(1 − lr·wd).
  double weight_decay = 0.0;
};

enum class WeightDecay { Coupled, Decoupled };

template <class S, WeightDecay Decay>
class AdamOptimizer {
 public:
  AdamOptimizer(const ParameterArena<S>& parameters, AdamConfig config)
      : config_(config), first_moment_(parameters.values().size(), S(0)),
        second_moment_(parameters.values().size(), S(0)) {
    if (!(config.learning_rate >= 0) || !(config.beta1 >= 0 && config.beta1 < 1) ||
        !(config.beta2 >= 0 && config.beta2 < 1) || !(config.epsilon > 0) || !(config.weight_decay >= 0))
      throw Error("invalid Adam configuration (need lr >= 0, 0 <= beta < 1, eps > 0, weight_decay >= 0)");
  }

  // One update from the gradients in the arena (which it leaves as they are).
  void step(ParameterArena<S>& parameters) {
    auto values = parameters.values();
    auto grads = parameters.grads();
    if (values.size() != first_moment_.size()) throw Error("Adam: parameter arena size changed");
    ++steps_;
    const double lr = config_.learning_rate;
    const auto b1 = S(config_.beta1), b2 = S(config_.beta2);
    const auto bias1 = S(1.0 - std::pow(config_.beta1, double(steps_)));
    const auto sqrt_bias2 = S(std::sqrt(1.0 - std::pow(config_.beta2, double(steps_))));
    const auto step_size = S(lr) / bias1;
    const auto eps = S(config_.epsilon);
    const auto wd = S(config_.weight_decay);
    const auto decay_factor = S(1.0 - lr * config_.weight_decay);
    // Chunks small enough for L1, so Eigen's vectorised expressions (std::sqrt in a plain
    // loop does not vectorise under errno semantics) cost one pass over memory, not four.
    // With gemm's thread pool the chunks are split into contiguous ranges, one per thread;
    // each element's update is the same whichever thread computes it.
    using Chunk = Eigen::Map<Eigen::Array<S, Eigen::Dynamic, 1>>;
    constexpr std::size_t chunk_size = 1024;
    const std::size_t size = values.size();
    const std::size_t chunks = (size + chunk_size - 1) / chunk_size;
    S* const pv = values.data();
    const S* const gv = grads.data();
    S* const mv = first_moment_.data();
    S* const vv = second_moment_.data();
    auto update = [&](int part, int parts) noexcept {
      const std::size_t first = chunks * std::size_t(part) / std::size_t(parts) * chunk_size;
      const std::size_t last = std::min(size, chunks * std::size_t(part + 1) / std::size_t(parts) * chunk_size);
      for (std::size_t begin = first; begin < last; begin += chunk_size) {
        const auto n = static_cast<Eigen::Index>(std::min(chunk_size, last - begin));
        Chunk p(pv + begin, n), m(mv + begin, n), v(vv + begin, n);
        Eigen::Map<const Eigen::Array<S, Eigen::Dynamic, 1>> g(gv + begin, n);
        if constexpr (Decay == WeightDecay::Coupled) {
          if (wd != S(0)) {
            m = b1 * m + (S(1) - b1) * (g + wd * p);
            v = b2 * v + (S(1) - b2) * (g + wd * p).square();
          } else {
            m = b1 * m + (S(1) - b1) * g;
            v = b2 * v + (S(1) - b2) * g.square();
          }
        } else {
          p *= decay_factor;
          m = b1 * m + (S(1) - b1) * g;
          v = b2 * v + (S(1) - b2) * g.square();
        }
        p -= step_size * m / (v.sqrt() / sqrt_bias2 + eps);
      }
    };
    // A part of fewer than 8 chunks is not worth the hand-off.
    const int parts = int(std::min<std::size_t>(std::size_t(pool_threads()), std::max<std::size_t>(1, chunks / 8)));
    if (parts > 1) {
      parallel_for(parts, update);
    } else {
      update(0, 1);
    }
  }

  void set_learning_rate(double learning_rate) { config_.learning_rate = learning_rate; }
  const AdamConfig& config() const { return config_; }

  // Optimizer state, for checkpoints.
  std::int64_t steps() const { return steps_; }
  std::vector<S>& first_moment() { return first_moment_; }
  std::vector<S>& second_moment() { return second_moment_; }
  const std::vector<S>& first_moment() const { return first_moment_; }
  const std::vector<S>& second_moment() const { return second_moment_; }
  void set_steps(std::int64_t steps) { steps_ = steps; }

 private:
  AdamConfig config_;
  std::vector<S> first_moment_;
  std::vector<S> second_moment_;
  std::int64_t steps_ = 0;
};

template <class S>
using Adam = AdamOptimizer<S, WeightDecay::Coupled>;
template <class S>
using AdamW = AdamOptimizer<S, WeightDecay::Decoupled>;

// PyTorch's AdamW default weight decay.
inline AdamConfig adamw_defaults(double learning_rate) { return {learning_rate, 0.9, 0.999, 1e-8, 1e-2}; }

}  // namespace gcrl::nn
