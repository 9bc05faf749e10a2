// The step shared by Gymnasium's v4 planar MuJoCo locomotion tasks (Hopper, Walker2d,
// HalfCheetah; the same defaults as the gym v3 classes that D4RL's datasets and Decision
// Transformer's evaluation used). Each task is a Spec (its MJCF, constants and health rule,
// see hopper.hpp, walker2d.hpp, half_cheetah.hpp) plugged into PlanarLocomotion<Spec>:
//
//   step(a):  a <- clip(a, -1, 1);  x_before = qpos[0];  ctrl <- a;  frame_skip x mj_step
//             dt = timestep * frame_skip,  x_velocity = (qpos[0] - x_before) / dt
//             reward = (w_forward * x_velocity + healthy_reward) - w_ctrl * sum(a^2)
//             terminated = not healthy (after the step; healthy_reward is paid on that step too)
//             truncated  = this is step 1000 (or later) since reset()
//   obs:      qpos[1:] then clip(qvel, -limit, limit) (limit 10, or none for HalfCheetah)
//   reset:    mj_resetData; qpos = qpos0 + U(-n, n); qvel = U(-n, n) or n_v * N(0, 1); mj_forward
//
// Choices where the implementation is not forced by the reference:
// - The environment owns the 1000-step limit (Gymnasium puts it in a TimeLimit wrapper):
//   `truncated` comes from the counter reset() zeroes; set_state() leaves the counter alone.
//   As with TimeLimit, `terminated` and `truncated` may both be true on step 1000.
// - The action is clipped before anything uses it, so the control cost is that of the torque
//   actually applied. Gymnasium v4 charges the raw action (MuJoCo's ctrllimited clamps only
//   the torque); D4RL's wrapper clipped first, as here. Within [-1, 1] the two agree.
// - Gymnasium's mj_rnePostConstraint after stepping is left out: it fills cacc/cfrc_* only,
//   which neither the observation, the reward nor the next step reads.
// - The reset noise (-w + 2w * u) and the sum of squared actions are rounded once (std::fma),
//   so that they do not depend on how the compiler contracts each inlined call site: with
//   GCC's default -ffp-contract=fast two resets from equal seeds at different call sites
//   differed in the last bit before. Against numpy's rounding they differ by an ulp at most.
// - set_state(qpos, qvel) is Gymnasium's: it writes the state and calls mj_forward, keeping
//   time and the solver's warm start. Copies of an environment (mj_copyData) continue bit
//   for bit; a restored (qpos, qvel) continues within the solver's tolerance.
#pragma once

#include <mujoco/mujoco.h>

#include <algorithm>
#include <cassert>
#include <cmath>
#include <concepts>
#include <string>
#include <string_view>

#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/mujoco_model.hpp"

namespace gcrl::env {

// How reset() perturbs the initial velocities: Hopper and Walker2d draw U(-n, n), HalfCheetah
// draws n * N(0, 1).
enum class VelocityNoise { Uniform, Normal };

// What a planar locomotion task states about itself. All members are static.
template <class S>
concept PlanarLocomotionSpec = requires(const Vec<double, S::nq>& qpos, const Vec<double, S::nv>& qvel) {
  { S::env_name() } -> std::convertible_to<const char*>;
  { S::mjcf } -> std::convertible_to<std::string_view>;
  { S::mjcf_filename } -> std::convertible_to<const char*>;
  { S::nq } -> std::convertible_to<int>;
  { S::nv } -> std::convertible_to<int>;
  { S::action_dim } -> std::convertible_to<int>;
  { S::frame_skip } -> std::convertible_to<int>;
  { S::forward_reward_weight } -> std::convertible_to<double>;
  { S::ctrl_cost_weight } -> std::convertible_to<double>;
  { S::healthy_reward } -> std::convertible_to<double>;
  { S::observed_velocity_limit } -> std::convertible_to<double>;  // +infinity: no clipping
  { S::reset_qpos_noise } -> std::convertible_to<double>;
  { S::reset_qvel_noise } -> std::convertible_to<double>;
  { S::reset_qvel_distribution } -> std::convertible_to<VelocityNoise>;
  { S::is_healthy(qpos, qvel) } -> std::same_as<bool>;
};

// One MuJoCo locomotion task: the Spec's constants and health rule are members too
// (Hopper::healthy_z_min and so on), the compiled model is shared by every instance of a
// type, and each instance owns its mjData.
template <PlanarLocomotionSpec Spec>
class PlanarLocomotion : public Spec {
 public:
  static constexpr int nq = Spec::nq;
  static constexpr int nv = Spec::nv;
  static constexpr int action_dim = Spec::action_dim;
  static constexpr int obs_dim = (nq - 1) + nv;  // qpos without x, then qvel
  static constexpr double action_low = -1.0;
  static constexpr double action_high = 1.0;
  static constexpr int max_episode_steps = 1000;

  using Observation = Vec<double, obs_dim>;
  using Action = Vec<double, action_dim>;
  using Qpos = Vec<double, nq>;
  using Qvel = Vec<double, nv>;

  // The terms of the last step's reward (Gymnasium's info dict):
  // reward = (forward_reward + healthy_reward) - ctrl_cost.
  struct RewardTerms {
    double x_position = 0.0;  // qpos[0] after the step
    double x_velocity = 0.0;  // (x after - x before) / dt
    double forward_reward = 0.0;
    double ctrl_cost = 0.0;
    double healthy_reward = 0.0;
    friend bool operator==(const RewardTerms&, const RewardTerms&) = default;
  };

  // At qpos0, at rest (call reset() for an episode's noisy start).
  PlanarLocomotion() : data_(shared_model()), dt_(data_.model()->opt.timestep * Spec::frame_skip) {
    mj_forward(data_.model(), data_.get());
  }

  const char* name() const { return Spec::env_name(); }

  // The compiled model, loaded once per task and shared by every instance. Throws
  // gcrl::Error if the MJCF does not compile or disagrees with the Spec's dimensions.
  static const ModelHandle& shared_model() {
    static const ModelHandle model = [] {
      ModelHandle compiled = load_model_from_xml(Spec::mjcf, Spec::mjcf_filename);
      if (compiled->nq != nq || compiled->nv != nv || compiled->nu != action_dim) {
        throw Error(std::string("'") + Spec::mjcf_filename + "': expected nq/nv/nu " + std::to_string(nq) +
                    "/" + std::to_string(nv) + "/" + std::to_string(action_dim) + ", found " +
                    std::to_string(compiled->nq) + "/" + std::to_string(compiled->nv) + "/" +
                    std::to_string(compiled->nu));
      }
      return compiled;
    }();
    return model;
  }

  // Starts an episode at qpos0 plus the task's noise, and zeroes the step counter.
  Observation reset(Rng& rng) {
    const mjModel* m = data_.model();
    mjData* d = data_.get();
    mj_resetData(m, d);
    for (int i = 0; i < nq; ++i) d->qpos[i] = m->qpos0[i] + symmetric_uniform(rng, Spec::reset_qpos_noise);
    for (int i = 0; i < nv; ++i) {
      d->qvel[i] = Spec::reset_qvel_distribution == VelocityNoise::Uniform
                       ? symmetric_uniform(rng, Spec::reset_qvel_noise)
                       : Spec::reset_qvel_noise * rng.normal();
    }
    mj_forward(m, d);
    elapsed_steps_ = 0;
    last_terms_ = RewardTerms{};
    return observation();
  }

  StepResult<Observation> step(const Action& action) {
    assert(action.allFinite());
    const mjModel* m = data_.model();
    mjData* d = data_.get();
    double squared_action = 0.0;
    for (int i = 0; i < action_dim; ++i) {
      const double a = std::clamp(action[i], action_low, action_high);
      d->ctrl[i] = a;
      squared_action = std::fma(a, a, squared_action);  // fused on purpose: see symmetric_uniform
    }
    const double x_before = d->qpos[0];
    for (int frame = 0; frame < Spec::frame_skip; ++frame) mj_step(m, d);
    ++elapsed_steps_;

    RewardTerms& terms = last_terms_;
    terms.x_position = d->qpos[0];
    terms.x_velocity = (terms.x_position - x_before) / dt_;
    terms.forward_reward = Spec::forward_reward_weight * terms.x_velocity;
    terms.ctrl_cost = Spec::ctrl_cost_weight * squared_action;
    terms.healthy_reward = Spec::healthy_reward;
    const double reward = (terms.forward_reward + terms.healthy_reward) - terms.ctrl_cost;
    return {observation(), reward, !healthy(), elapsed_steps_ >= max_episode_steps};
  }

  // qpos[1:] then the (clipped) velocities, as Gymnasium's _get_obs.
  Observation observation() const {
    const mjData* d = data_.get();
    Observation obs;
    for (int i = 1; i < nq; ++i) obs[i - 1] = d->qpos[i];
    for (int i = 0; i < nv; ++i) {
      obs[nq - 1 + i] = std::clamp(d->qvel[i], -Spec::observed_velocity_limit, Spec::observed_velocity_limit);
    }
    return obs;
  }

  bool healthy() const { return Spec::is_healthy(qpos(), qvel()); }

  // The MuJoCo state (D4RL's infos/qpos and infos/qvel are these, read before the action).
  Qpos qpos() const { return Eigen::Map<const Qpos>(data_->qpos); }
  Qvel qvel() const { return Eigen::Map<const Qvel>(data_->qvel); }

  // Gymnasium's set_state: writes qpos and qvel and recomputes positions and contacts.
  void set_state(const Qpos& qpos, const Qvel& qvel) {
    assert(qpos.allFinite() && qvel.allFinite());
    mjData* d = data_.get();
    Eigen::Map<Qpos>(d->qpos) = qpos;
    Eigen::Map<Qvel>(d->qvel) = qvel;
    mj_forward(data_.model(), d);
  }

  const RewardTerms& last_reward_terms() const { return last_terms_; }
  int elapsed_steps() const { return elapsed_steps_; }
  double dt() const { return dt_; }  // seconds per environment step

  // Direct access for tests, benchmarks and rendering.
  const mjModel* model() const { return data_.model(); }
  mjData* data() { return data_.get(); }
  const mjData* data() const { return data_.get(); }

 private:
  // U(-w, w) as -w + 2w * u rounded once. Written as std::fma because a plain a + b * c may or
  // may not be contracted into an FMA at each inlined call site (GCC's default for GNU C++
  // with -march=native), which made two reset() calls with equal seeds differ in the last bit.
  static double symmetric_uniform(Rng& rng, double half_width) {
    return std::fma(2.0 * half_width, rng.uniform(), -half_width);
  }

  SimData data_;
  double dt_;
  int elapsed_steps_ = 0;
  RewardTerms last_terms_{};
};

}  // namespace gcrl::env
