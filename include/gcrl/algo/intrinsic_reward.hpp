// The intrinsic reward of the report's third arc, eq. 32: r_t = −‖ẑ_{t+1} − z_{t+1}‖², with
// ẑ_{t+1} = P(z_t, g) the goal-conditioned dynamics model's prediction and z_{t+1} the latent
// of the state actually reached; 0 on the step that ends the episode (as the reference does).
//
// IntrinsicReward<Env, Predictor> is an environment wrapper that puts this reward in place of
// the environment's. The predictor is reached through a concept: predict_next(observation)
// gives ẑ_{t+1} for the current observation (which holds the goal), latent(observation) gives
// z of an observation. The wrapped environment's success (its termination, or its
// last_step_succeeded()) and its own reward stay available for logging.
#pragma once

#include <concepts>
#include <utility>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"

namespace gcrl::algo {

template <class Predicted, class Actual>
double intrinsic_reward(const Eigen::MatrixBase<Predicted>& predicted, const Eigen::MatrixBase<Actual>& actual,
                        bool episode_ended) {
  if (episode_ended) return 0.0;
  return -double((predicted - actual).squaredNorm());
}

template <class P, class Env>
concept NextLatentPredictor = requires(const P& predictor, const typename Env::Observation& observation) {
  { predictor.predict_next(observation) };
  { predictor.latent(observation) };
  { (predictor.predict_next(observation) - predictor.latent(observation)).squaredNorm() } -> std::convertible_to<double>;
};

template <env::Environment Env, NextLatentPredictor<Env> Predictor>
class IntrinsicReward : public env::ActionSpaceOf<Env> {
 public:
  using Inner = Env;
  using Observation = typename Env::Observation;
  using Action = typename Env::Action;
  static constexpr int obs_dim = Env::obs_dim;

  // scale multiplies eq. 32's reward (1: the reference's).
  IntrinsicReward(Env env, const Predictor& predictor, double scale = 1.0)
      : env_(std::move(env)), predictor_(&predictor), scale_(scale) {}

  Observation reset(Rng& rng) {
    current_ = env_.reset(rng);
    return current_;
  }

  env::StepResult<Observation> step(const Action& action) {
    const auto predicted = predictor_->predict_next(current_);
    auto result = env_.step(action);
    if constexpr (requires { { env_.last_step_succeeded() } -> std::convertible_to<bool>; })
      succeeded_ = env_.last_step_succeeded();
    else
      succeeded_ = result.terminated;
    extrinsic_reward_ = result.reward;
    result.reward = scale_ * intrinsic_reward(predicted, predictor_->latent(result.observation),
                                              result.terminated || result.truncated);
    current_ = result.observation;
    return result;
  }

  bool last_step_succeeded() const { return succeeded_; }
  double last_extrinsic_reward() const { return extrinsic_reward_; }
  const char* name() const
    requires requires(const Env& e) { e.name(); }
  {
    return env_.name();
  }
  Env& inner() { return env_; }

 private:
  Env env_;
  const Predictor* predictor_;
  double scale_ = 1.0;
  Observation current_ = Observation::Zero();
  bool succeeded_ = false;
  double extrinsic_reward_ = 0.0;
};

}  // namespace gcrl::algo
