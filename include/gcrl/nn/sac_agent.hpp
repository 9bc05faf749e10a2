// SAC's learner, nn::SacAgent: soft actor-critic with twin Q critics and automatic entropy
// tuning (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications",
// arXiv:1812.05905: §4.2 for the critics and the actor, §5 for α), as cleanRL's
// sac_continuous_action.py writes it, with every backward pass written out by hand.
//
//   actor   s → 256 → ReLU → 256 → ReLU → (μ, ℓ), a tanh-squashed Gaussian (nn/tanh_gaussian.hpp)
//   critics Q_k(s, a) = MLP(s‖a) → 256 → ReLU → 256 → ReLU → 1, k = 1, 2, and EMA targets Q̄_k
//
// One update on a batch (s, a, r, s', m), m = 1 − terminated (Gymnasium: a truncated
// transition still bootstraps), in cleanRL's order:
//   critics  y = r + γ·m·(min_k Q̄_k(s', a') − α·log π(a'|s')),  a' ~ π(·|s')
//            L_Q = mean((Q_1(s, a) − y)²) + mean((Q_2(s, a) − y)²)
//   actor    L_π = mean(α·log π(ã|s) − min_k Q_k(s, ã)),  ã = tanh(μ + σ·ε) (reparameterised)
//            with the just-updated critics; the gradient flows through the critics into ã, then
//            through tanh and the Gaussian into the actor. The critics' input gradient is computed
//            without touching their parameter gradients, so the actor loss cannot move them.
//   α        L_α = −log α · mean(log π(ã|s) + H̄),  H̄ = −action_dim by default (SB3's form)
//   targets  θ̄ ← (1 − τ)·θ̄ + τ·θ
// The actor and the critics see actions in [−1, 1]^A, the squashed space; the driver scales them
// to the environment's box. Adam everywhere (PyTorch's defaults but the learning rates), one
// optimizer per parameter arena: the actor, both critics together, and log α.
//
// Dimensions (observation, action, hidden widths) are template parameters; every buffer of an
// update is sized for the config's batch at construction, so an update allocates nothing.
//
// Its settings are a SacAgentConfig (core/sac_agent_types.hpp, also nn::SacAgentConfig); the
// training loop (algo/sac.hpp) drives it through algo::sac::AgentFor, and the umbrella header
// gcrl/sac.hpp puts the two together (gcrl::sac::AgentOf<Env>).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <tuple>
#include <type_traits>
#include <utility>
#include <vector>

#include "gcrl/core/error.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/sac_agent_types.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/core/transition_batch.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/ema.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/nn/linear.hpp"
#include "gcrl/nn/mlp.hpp"
#include "gcrl/nn/tanh_gaussian.hpp"

namespace gcrl::nn {

// The learner's settings and what an update measured are defined in core/ (shared with the
// training loop); here under the nn names too.
using gcrl::SacAgentConfig;
using gcrl::SacUpdateStats;

namespace sac_detail {

// dx of an MLP (ReLU between layers) for dL/dOutput already in ws.output_gradient(), without
// accumulating its parameter gradients: dx_I = dy_I · W_I, masked by the ReLU of layer I − 1.
template <std::size_t I, class S, class Net>
void mlp_input_gradient(const Net& net, typename Net::Workspace& ws, Rows<S, Net::in_features>& dx) {
  const auto& layer = std::get<I>(net.layers);
  using Layer = std::remove_cvref_t<decltype(layer)>;
  constexpr int in = Layer::in_features, out = Layer::out_features;
  const auto& dy = std::get<I>(ws.gradients);
  const auto batch = static_cast<int>(dy.rows());
  if constexpr (I == 0) {
    dx.resize(batch, in);
    nn::gemm<S>(nn::Trans::No, nn::Trans::No, batch, in, out, S(1), dy.data(), out, layer.weight.data(), in, S(0),
                dx.data(), in);
  } else {
    auto& dinput = std::get<I - 1>(ws.gradients);
    dinput.resize(batch, in);
    nn::gemm<S>(nn::Trans::No, nn::Trans::No, batch, in, out, S(1), dy.data(), out, layer.weight.data(), in, S(0),
                dinput.data(), in);
    nn::ReLU::backward(std::get<I - 1>(ws.outputs), dinput, dinput);
    mlp_input_gradient<I - 1, S>(net, ws, dx);
  }
}

// Sizes every activation and gradient of an MLP workspace, so the first forward allocates nothing.
template <class Workspace>
void reserve_workspace(Workspace& ws, Eigen::Index rows) {
  std::apply([&](auto&... m) { (m.resize(rows, std::remove_cvref_t<decltype(m)>::ColsAtCompileTime), ...); },
             ws.outputs);
  std::apply([&](auto&... m) { (m.resize(rows, std::remove_cvref_t<decltype(m)>::ColsAtCompileTime), ...); },
             ws.gradients);
}

template <class S>
void write_optimizer(SafetensorsWriter& writer, const nn::Adam<S>& optimizer, const std::string& prefix) {
  const auto n = static_cast<std::int64_t>(optimizer.first_moment().size());
  writer.add(prefix + "first_moment", {n}, optimizer.first_moment());
  writer.add(prefix + "second_moment", {n}, optimizer.second_moment());
  writer.add(prefix + "steps", {1}, std::vector<std::int64_t>{optimizer.steps()});
}

template <class S>
struct StagedOptimizer {
  std::vector<S> first_moment, second_moment;
  std::int64_t steps = 0;
};

template <class S>
StagedOptimizer<S> stage_optimizer(SafetensorsFile& file, const nn::Adam<S>& optimizer, const std::string& prefix) {
  const auto n = static_cast<std::int64_t>(optimizer.first_moment().size());
  StagedOptimizer<S> staged{std::vector<S>(std::size_t(n)), std::vector<S>(std::size_t(n)), 0};
  file.read(prefix + "first_moment", {n}, std::span<S>(staged.first_moment));
  file.read(prefix + "second_moment", {n}, std::span<S>(staged.second_moment));
  std::int64_t steps = 0;
  file.read(prefix + "steps", {1}, std::span<std::int64_t>(&steps, 1));
  if (steps < 0) throw Error(file.path() + ": tensor '" + prefix + "steps' is negative");
  staged.steps = steps;
  return staged;
}

template <class S>
void commit_optimizer(nn::Adam<S>& optimizer, StagedOptimizer<S>&& staged) {
  optimizer.first_moment() = std::move(staged.first_moment);
  optimizer.second_moment() = std::move(staged.second_moment);
  optimizer.set_steps(staged.steps);
}

}  // namespace sac_detail

template <class S, int ObsDim, int ActionDim, int ActorHidden = 256, int CriticHidden = ActorHidden>
class SacAgent {
 public:
  using Scalar = S;
  static constexpr int obs_dim = ObsDim;
  static constexpr int action_dim = ActionDim;
  static constexpr int actor_hidden = ActorHidden;
  static constexpr int critic_hidden = CriticHidden;
  static constexpr int critic_input_dim = ObsDim + ActionDim;

  using Trunk = nn::Mlp<S, nn::ReLU, ObsDim, ActorHidden, ActorHidden>;  // ReLU on its output added here
  using Head = nn::Linear<S, ActorHidden, ActionDim>;
  using Critic = nn::Mlp<S, nn::ReLU, critic_input_dim, CriticHidden, CriticHidden, 1>;
  using Squash = nn::TanhGaussian<S, ActionDim>;
  using Batch = TransitionBatch<S, ObsDim, ActionDim>;
  using Observation = Vec<double, ObsDim>;
  using Action = Vec<double, ActionDim>;  // in [−1, 1]^A
  static constexpr std::size_t actor_arena_size = Trunk::arena_size + 2 * Head::arena_size;
  static constexpr std::size_t critic_arena_size = 2 * Critic::arena_size;

  // One actor pass over a batch: what its backward needs.
  struct ActorPass {
    typename Trunk::Workspace trunk;
    Rows<S, ActionDim> mean, raw_log_std;
    typename Squash::Cache squash;
    Rows<S, ActionDim> dmean, draw_log_std;
    void reserve(Eigen::Index rows) {
      sac_detail::reserve_workspace(trunk, rows);
      mean.resize(rows, ActionDim);
      raw_log_std.resize(rows, ActionDim);
      squash.resize(rows);
      dmean.resize(rows, ActionDim);
      draw_log_std.resize(rows, ActionDim);
    }
    const Rows<S, ActorHidden>& features() const { return std::get<Trunk::num_layers - 1>(trunk.outputs); }
    const Rows<S, ActionDim>& action() const { return squash.action; }
    const Rows<S, 1>& log_prob() const { return squash.log_prob; }
  };

  // Weights as PyTorch's nn.Linear initialises them; the targets start as copies of the critics.
  SacAgent(const SacAgentConfig& config, Rng& rng)
      : actor_arena_((config.validate(), actor_arena_size)), critic_arena_(critic_arena_size), target_arena_(critic_arena_size),
        alpha_arena_(ParameterArena<S>::footprint(1)),
        trunk_(actor_arena_, "trunk"), mean_head_(actor_arena_, "mean"), log_std_head_(actor_arena_, "log_std"),
        q1_(critic_arena_, "q1"), q2_(critic_arena_, "q2"), target_q1_(target_arena_, "q1"),
        target_q2_(target_arena_, "q2"), log_alpha_(alpha_arena_.take("log_alpha", {1})),
        actor_optimizer_(actor_arena_, adam_config(config.actor_learning_rate, config)),
        critic_optimizer_(critic_arena_, adam_config(config.critic_learning_rate, config)),
        alpha_optimizer_(alpha_arena_, adam_config(config.alpha_learning_rate, config)) {
    configure(config);
    trunk_.init_default(rng);
    mean_head_.init_default(rng);
    log_std_head_.init_default(rng);
    q1_.init_default(rng);
    q2_.init_default(rng);
    target_arena_.copy_values_from(critic_arena_);
    log_alpha_.value[0] = S(std::log(config.initial_alpha));
    reserve_single();
    nn::detail::allocate_thread_workspace();  // gemm's packing buffer, once per thread
  }
  SacAgent(const SacAgent&) = delete;
  SacAgent& operator=(const SacAgent&) = delete;

  // Takes the config's learning rates, γ, τ, α tuning and batch size (the training loop calls
  // it with its own config, a SacAgentConfig). initial_alpha is read at construction only.
  void configure(const SacAgentConfig& config) {
    config.validate();
    gamma_ = config.gamma;
    tau_ = config.tau;
    autotune_alpha_ = config.autotune_alpha;
    target_entropy_ = config.target_entropy.value_or(-double(ActionDim));
    actor_optimizer_.set_learning_rate(config.actor_learning_rate);
    critic_optimizer_.set_learning_rate(config.critic_learning_rate);
    alpha_optimizer_.set_learning_rate(config.alpha_learning_rate);
    reserve(config.batch_size);
  }

  // Sizes every buffer of an update for `rows` transitions.
  void reserve(Eigen::Index rows) {
    next_pass_.reserve(rows);
    pass_.reserve(rows);
    sac_detail::reserve_workspace(q1_ws_, rows);
    sac_detail::reserve_workspace(q2_ws_, rows);
    sac_detail::reserve_workspace(target_q1_ws_, rows);
    sac_detail::reserve_workspace(target_q2_ws_, rows);
    critic_input_.resize(rows, critic_input_dim);
    next_critic_input_.resize(rows, critic_input_dim);
    critic_input_gradient1_.resize(rows, critic_input_dim);
    critic_input_gradient2_.resize(rows, critic_input_dim);
    daction_.resize(rows, ActionDim);
    dlog_prob_.resize(rows, 1);
    targets_.resize(rows, 1);
    noise_.resize(rows, ActionDim);
    next_noise_.resize(rows, ActionDim);
  }

  ParameterArena<S>& actor_parameters() { return actor_arena_; }
  const ParameterArena<S>& actor_parameters() const { return actor_arena_; }
  ParameterArena<S>& critic_parameters() { return critic_arena_; }
  const ParameterArena<S>& critic_parameters() const { return critic_arena_; }
  ParameterArena<S>& target_parameters() { return target_arena_; }
  const ParameterArena<S>& target_parameters() const { return target_arena_; }
  ParameterArena<S>& alpha_parameters() { return alpha_arena_; }
  const ParameterArena<S>& alpha_parameters() const { return alpha_arena_; }
  nn::Adam<S>& actor_optimizer() { return actor_optimizer_; }
  nn::Adam<S>& critic_optimizer() { return critic_optimizer_; }
  nn::Adam<S>& alpha_optimizer() { return alpha_optimizer_; }

  double log_alpha() const { return double(log_alpha_.value[0]); }
  double alpha() const { return std::exp(log_alpha()); }
  double gamma() const { return gamma_; }
  double tau() const { return tau_; }
  double target_entropy() const { return target_entropy_; }

  // ---- acting (one observation) -------------------------------------------------------------

  // A draw from π(·|s), in [−1, 1]^A.
  Action act(const Observation& observation, Rng& rng) {
    load_single(observation);
    Squash::sample_noise(rng, single_noise_);
    actor_forward(single_observation_, single_noise_, single_pass_);
    Action action;
    for (int j = 0; j < ActionDim; ++j) action[j] = double(single_pass_.action()(0, j));
    return action;
  }

  // The deterministic policy tanh(μ(s)), for evaluation.
  Action deterministic_action(const Observation& observation) {
    load_single(observation);
    actor_heads(single_observation_, single_pass_);
    Action action;
    for (int j = 0; j < ActionDim; ++j) action[j] = std::tanh(double(single_pass_.mean(0, j)));
    return action;
  }

  // ---- the update -----------------------------------------------------------------------------

  // One full update on a batch: critics, actor, α, targets.
  SacUpdateStats update(const Batch& batch, Rng& rng) {
    SacUpdateStats stats;
    stats.alpha = alpha();
    next_noise_.resize(batch.size(), ActionDim);
    Squash::sample_noise(rng, next_noise_);
    stats.critic_loss = critic_step(batch, next_noise_);
    stats.mean_q = mean_q_;
    noise_.resize(batch.size(), ActionDim);
    Squash::sample_noise(rng, noise_);
    stats.actor_loss = actor_step(batch.observations, noise_);
    stats.mean_log_prob = mean_log_prob_;
    stats.alpha_loss = alpha_step(mean_log_prob_);
    update_targets();
    return stats;
  }

  // Each part, as update() runs them; the losses are of the parameters before the step.
  double critic_step(const Batch& batch, const Rows<S, ActionDim>& next_noise) {
    const double loss = accumulate_critic_gradients(batch, next_noise);
    critic_optimizer_.step(critic_arena_);
    return loss;
  }
  double actor_step(const Rows<S, ObsDim>& observations, const Rows<S, ActionDim>& noise) {
    const double loss = accumulate_actor_gradients(observations, noise);
    actor_optimizer_.step(actor_arena_);
    return loss;
  }
  // mean_log_prob: of the actor step's actions (no gradient flows back into the actor).
  double alpha_step(double mean_log_prob) {
    const double loss = accumulate_alpha_gradient(mean_log_prob);
    if (autotune_alpha_) alpha_optimizer_.step(alpha_arena_);
    return loss;
  }
  void update_targets() { nn::ema_update(target_arena_, critic_arena_, 1.0 - tau_); }

  // ---- the losses and their gradients (forward-only versions for finite differences) ----------

  // L_Q, with y from the targets and a' = the actor's sample at s' with next_noise.
  double critic_loss(const Batch& batch, const Rows<S, ActionDim>& next_noise) {
    compute_targets(batch, next_noise);
    return critic_forward(batch);
  }
  // The same, and sets the critics' gradients to dL_Q/dθ (they are zeroed first).
  double accumulate_critic_gradients(const Batch& batch, const Rows<S, ActionDim>& next_noise) {
    const double loss = critic_loss(batch, next_noise);
    const auto rows = q1_ws_.output().rows();
    const S scale = S(2.0 / double(rows));
    auto& dq1 = q1_ws_.output_gradient();
    auto& dq2 = q2_ws_.output_gradient();
    dq1.resize(rows, 1);
    dq2.resize(rows, 1);
    dq1.array() = scale * (q1_ws_.output().array() - targets_.array());
    dq2.array() = scale * (q2_ws_.output().array() - targets_.array());
    critic_arena_.zero_grad();
    q1_.backward(critic_input_, q1_ws_, nullptr);
    q2_.backward(critic_input_, q2_ws_, nullptr);
    return loss;
  }

  // L_π at the given noise, with the critics as they are.
  double actor_loss(const Rows<S, ObsDim>& observations, const Rows<S, ActionDim>& noise) {
    actor_forward(observations, noise, pass_);
    fill_critic_input(observations, pass_.action(), critic_input_);
    const auto& q1 = q1_.forward(critic_input_, q1_ws_);
    const auto& q2 = q2_.forward(critic_input_, q2_ws_);
    const auto& log_prob = pass_.log_prob();
    const double a = alpha();
    double total = 0.0, log_prob_sum = 0.0;
    for (Eigen::Index r = 0; r < q1.rows(); ++r) {
      total += a * double(log_prob(r, 0)) - double(std::min(q1(r, 0), q2(r, 0)));
      log_prob_sum += double(log_prob(r, 0));
    }
    mean_log_prob_ = log_prob_sum / double(q1.rows());
    return total / double(q1.rows());
  }
  // The same, and sets the actor's gradients to dL_π/dθ (zeroed first); the critics'
  // parameters and gradients are left as they are.
  double accumulate_actor_gradients(const Rows<S, ObsDim>& observations, const Rows<S, ActionDim>& noise) {
    const double loss = actor_loss(observations, noise);
    const auto rows = observations.rows();
    const S inv = S(1.0 / double(rows));
    auto& dq1 = q1_ws_.output_gradient();
    auto& dq2 = q2_ws_.output_gradient();
    dq1.resize(rows, 1);
    dq2.resize(rows, 1);
    const auto& q1 = q1_ws_.output();
    const auto& q2 = q2_ws_.output();
    for (Eigen::Index r = 0; r < rows; ++r) {
      const bool first = q1(r, 0) <= q2(r, 0);  // the min's gradient goes to the smaller critic
      dq1(r, 0) = first ? -inv : S(0);
      dq2(r, 0) = first ? S(0) : -inv;
    }
    sac_detail::mlp_input_gradient<Critic::num_layers - 1, S>(q1_, q1_ws_, critic_input_gradient1_);
    sac_detail::mlp_input_gradient<Critic::num_layers - 1, S>(q2_, q2_ws_, critic_input_gradient2_);
    daction_.resize(rows, ActionDim);
    daction_ = critic_input_gradient1_.template rightCols<ActionDim>() +
               critic_input_gradient2_.template rightCols<ActionDim>();
    dlog_prob_.resize(rows, 1);
    dlog_prob_.setConstant(S(alpha()) * inv);
    actor_arena_.zero_grad();
    actor_backward(observations, noise, pass_, daction_, dlog_prob_);
    return loss;
  }

  // L_α = −log α · (mean log π + H̄); its gradient (zeroed first) is −(mean log π + H̄).
  double alpha_loss(double mean_log_prob) const { return -log_alpha() * (mean_log_prob + target_entropy_); }
  double accumulate_alpha_gradient(double mean_log_prob) {
    alpha_arena_.zero_grad();
    log_alpha_.grad[0] = S(-(mean_log_prob + target_entropy_));
    return alpha_loss(mean_log_prob);
  }

  // ---- pieces the tests and the driver read -----------------------------------------------------

  // The critics' targets y of the last critic loss, one per row.
  const Rows<S, 1>& targets() const { return targets_; }
  // Q_1, Q_2 of the last critic forward (the critic loss's (s, a), or the actor loss's (s, ã)).
  const Rows<S, 1>& q1_values() const { return q1_ws_.output(); }
  const Rows<S, 1>& q2_values() const { return q2_ws_.output(); }
  // The actor pass at s' of the last critic loss (a' and log π(a'|s')), and at s of the last actor loss.
  const ActorPass& next_pass() const { return next_pass_; }
  const ActorPass& pass() const { return pass_; }
  double last_mean_log_prob() const { return mean_log_prob_; }

  // min_k Q̄_k(s, a) of the target critics, one per row.
  void target_min_q(const Rows<S, ObsDim>& observations, const Rows<S, ActionDim>& actions, Rows<S, 1>& out) {
    fill_critic_input(observations, actions, next_critic_input_);
    const auto& t1 = target_q1_.forward(next_critic_input_, target_q1_ws_);
    const auto& t2 = target_q2_.forward(next_critic_input_, target_q2_ws_);
    out = t1.cwiseMin(t2);
  }
  // The actor's sample at `observations` with `noise` (action and log-probability).
  const ActorPass& sample_actions(const Rows<S, ObsDim>& observations, const Rows<S, ActionDim>& noise) {
    actor_forward(observations, noise, next_pass_);
    return next_pass_;
  }

  // ---- checkpoints ---------------------------------------------------------------------------

  // Everything an update depends on: the four arenas (actor, critics, targets, log α) and the
  // three optimizers' moments and step counts.
  void write(SafetensorsWriter& writer, const std::string& prefix = "") const {
    nn::write_parameters(writer, actor_arena_, prefix + "actor.");
    nn::write_parameters(writer, critic_arena_, prefix + "critic.");
    nn::write_parameters(writer, target_arena_, prefix + "target.");
    nn::write_parameters(writer, alpha_arena_, prefix);
    sac_detail::write_optimizer(writer, actor_optimizer_, prefix + "actor_optimizer.");
    sac_detail::write_optimizer(writer, critic_optimizer_, prefix + "critic_optimizer.");
    sac_detail::write_optimizer(writer, alpha_optimizer_, prefix + "alpha_optimizer.");
  }

  struct Staged {
    std::vector<S> actor, critic, target, alpha;
    sac_detail::StagedOptimizer<S> actor_optimizer, critic_optimizer, alpha_optimizer;
  };
  // Reads and checks all of it (names, shapes, dtypes) without changing the agent.
  Staged stage(SafetensorsFile& file, const std::string& prefix = "") const {
    Staged staged;
    staged.actor = nn::stage_parameters(file, actor_arena_, prefix + "actor.");
    staged.critic = nn::stage_parameters(file, critic_arena_, prefix + "critic.");
    staged.target = nn::stage_parameters(file, target_arena_, prefix + "target.");
    staged.alpha = nn::stage_parameters(file, alpha_arena_, prefix);
    staged.actor_optimizer = sac_detail::stage_optimizer(file, actor_optimizer_, prefix + "actor_optimizer.");
    staged.critic_optimizer = sac_detail::stage_optimizer(file, critic_optimizer_, prefix + "critic_optimizer.");
    staged.alpha_optimizer = sac_detail::stage_optimizer(file, alpha_optimizer_, prefix + "alpha_optimizer.");
    return staged;
  }
  void commit(Staged&& staged) {
    nn::commit_parameters(actor_arena_, staged.actor);
    nn::commit_parameters(critic_arena_, staged.critic);
    nn::commit_parameters(target_arena_, staged.target);
    nn::commit_parameters(alpha_arena_, staged.alpha);
    sac_detail::commit_optimizer(actor_optimizer_, std::move(staged.actor_optimizer));
    sac_detail::commit_optimizer(critic_optimizer_, std::move(staged.critic_optimizer));
    sac_detail::commit_optimizer(alpha_optimizer_, std::move(staged.alpha_optimizer));
  }

 private:
  static nn::AdamConfig adam_config(double learning_rate, const SacAgentConfig& config) {
    return nn::AdamConfig{learning_rate, 0.9, 0.999, config.adam_epsilon, 0.0};
  }

  void reserve_single() {
    single_observation_.resize(1, ObsDim);
    single_noise_.resize(1, ActionDim);
    single_pass_.reserve(1);
  }
  void load_single(const Observation& observation) {
    for (int i = 0; i < ObsDim; ++i) single_observation_(0, i) = S(observation[i]);
  }

  static void fill_critic_input(const Rows<S, ObsDim>& observations, const Rows<S, ActionDim>& actions,
                                Rows<S, critic_input_dim>& input) {
    input.resize(observations.rows(), critic_input_dim);
    input.template leftCols<ObsDim>() = observations;
    input.template rightCols<ActionDim>() = actions;
  }

  // observations: B × ObsDim  →  pass.mean, pass.raw_log_std: B × A (features ReLU'd in place)
  void actor_heads(const Rows<S, ObsDim>& observations, ActorPass& pass) const {
    trunk_.forward(observations, pass.trunk);
    auto& features = std::get<Trunk::num_layers - 1>(pass.trunk.outputs);
    nn::ReLU::forward(features, features);
    mean_head_.forward(features, pass.mean);
    log_std_head_.forward(features, pass.raw_log_std);
  }
  // … and the squashed sample with `noise`: pass.action(), pass.log_prob().
  void actor_forward(const Rows<S, ObsDim>& observations, const Rows<S, ActionDim>& noise, ActorPass& pass) const {
    actor_heads(observations, pass);
    Squash::forward(pass.mean, pass.raw_log_std, noise, pass.squash);
  }
  // daction: B × A, dlog_prob: B  →  accumulates the actor's parameter gradients.
  void actor_backward(const Rows<S, ObsDim>& observations, const Rows<S, ActionDim>& noise, ActorPass& pass,
                      const Rows<S, ActionDim>& daction, const Rows<S, 1>& dlog_prob) {
    Squash::backward(pass.raw_log_std, noise, pass.squash, daction, dlog_prob, pass.dmean, pass.draw_log_std);
    const auto& features = pass.features();
    auto& dfeatures = pass.trunk.output_gradient();
    mean_head_.backward(features, pass.dmean, &dfeatures);
    log_std_head_.backward(features, pass.draw_log_std, nullptr);
    const auto rows = static_cast<int>(observations.rows());
    nn::gemm<S>(nn::Trans::No, nn::Trans::No, rows, ActorHidden, ActionDim, S(1), pass.draw_log_std.data(),
                ActionDim, log_std_head_.weight.data(), ActorHidden, S(1), dfeatures.data(), ActorHidden);
    nn::ReLU::backward(features, dfeatures, dfeatures);
    trunk_.backward(observations, pass.trunk, nullptr);
  }

  // y = r + γ·m·(min_k Q̄_k(s', a') − α·log π(a'|s')) into targets_.
  void compute_targets(const Batch& batch, const Rows<S, ActionDim>& next_noise) {
    actor_forward(batch.next_observations, next_noise, next_pass_);
    fill_critic_input(batch.next_observations, next_pass_.action(), next_critic_input_);
    const auto& t1 = target_q1_.forward(next_critic_input_, target_q1_ws_);
    const auto& t2 = target_q2_.forward(next_critic_input_, target_q2_ws_);
    const auto& log_prob = next_pass_.log_prob();
    const S a = S(alpha()), g = S(gamma_);
    targets_.resize(batch.size(), 1);
    targets_.array() = batch.rewards.array() +
                       g * batch.bootstrap.array() * (t1.array().min(t2.array()) - a * log_prob.array());
  }

  // L_Q at (s, a) against targets_.
  double critic_forward(const Batch& batch) {
    fill_critic_input(batch.observations, batch.actions, critic_input_);
    const auto& q1 = q1_.forward(critic_input_, q1_ws_);
    const auto& q2 = q2_.forward(critic_input_, q2_ws_);
    double loss = 0.0, q_sum = 0.0;
    for (Eigen::Index r = 0; r < q1.rows(); ++r) {
      const double e1 = double(q1(r, 0)) - double(targets_(r, 0));
      const double e2 = double(q2(r, 0)) - double(targets_(r, 0));
      loss += e1 * e1 + e2 * e2;
      q_sum += double(q1(r, 0));
    }
    mean_q_ = q_sum / double(q1.rows());
    return loss / double(q1.rows());
  }

  ParameterArena<S> actor_arena_;
  ParameterArena<S> critic_arena_;
  ParameterArena<S> target_arena_;
  ParameterArena<S> alpha_arena_;
  Trunk trunk_;
  Head mean_head_;
  Head log_std_head_;
  Critic q1_, q2_;
  Critic target_q1_, target_q2_;
  typename ParameterArena<S>::Slice log_alpha_;
  nn::Adam<S> actor_optimizer_;
  nn::Adam<S> critic_optimizer_;
  nn::Adam<S> alpha_optimizer_;

  double gamma_ = 0.99;
  double tau_ = 0.005;
  bool autotune_alpha_ = true;
  double target_entropy_ = -double(ActionDim);
  double mean_q_ = 0.0;
  double mean_log_prob_ = 0.0;

  // Update buffers, sized by reserve().
  ActorPass next_pass_, pass_;
  typename Critic::Workspace q1_ws_, q2_ws_, target_q1_ws_, target_q2_ws_;
  Rows<S, critic_input_dim> critic_input_, next_critic_input_;
  Rows<S, critic_input_dim> critic_input_gradient1_, critic_input_gradient2_;
  Rows<S, ActionDim> daction_;
  Rows<S, 1> dlog_prob_;
  Rows<S, 1> targets_;
  Rows<S, ActionDim> noise_, next_noise_;
  // Acting, one row.
  Rows<S, ObsDim> single_observation_;
  Rows<S, ActionDim> single_noise_;
  ActorPass single_pass_;
};

}  // namespace gcrl::nn
