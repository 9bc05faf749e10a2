// PPO: proximal policy optimisation with the clipped objective (Schulman et al. 2017), as
// cleanRL's ppo.py implements it, which the report's intrinsic-reward arc used (SPEC.md Arc 3,
// reference §4.3). Each update collects num_steps steps from each of num_envs copies of the
// environment, computes GAE advantages (algo/gae.hpp), and runs update_epochs passes of
// shuffled minibatches of the clipped loss (algo/ppo_loss.hpp), with per-minibatch advantage
// normalisation, global gradient-norm clipping and a linearly annealed Adam learning rate.
//
// Generic over the Environment concept (discrete or continuous actions) and over any policy
// satisfying PpoPolicyFor. As cleanRL, an episode's end (terminated or truncated) stops
// bootstrapping; bootstrap_truncated adds γ·V(final observation) to the reward of a truncated
// step instead (off by default, as in the reference).
//
// Logged per update, over the episodes that ended in its rollout: the success ratio (an
// episode succeeds when it ends terminated, or, when the environment offers
// last_step_succeeded(), when that says so) and the mean return of the reward PPO trained on.
#pragma once

#include <chrono>
#include <cmath>
#include <cstdint>
#include <string>
#include <tuple>
#include <vector>

#include "gcrl/algo/gae.hpp"
#include "gcrl/algo/ppo_loss.hpp"
#include "gcrl/algo/ppo_policy.hpp"
#include "gcrl/algo/training_events.hpp"
#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/gradient_clipping.hpp"

namespace gcrl::algo::ppo {

// cleanRL's defaults, as committed in the reference's ppo.py (reference §4.3).
struct Config {
  std::int64_t total_steps = 500'000;  // environment steps, all environments together
  int num_envs = 4;
  int num_steps = 128;                 // per environment per rollout (batch 512)
  int num_minibatches = 4;
  int update_epochs = 4;
  double learning_rate = 2.5e-4;
  bool anneal_lr = true;               // linearly to 0 over the run
  double adam_epsilon = 1e-5;
  double gamma = 0.99;
  double gae_lambda = 0.95;
  bool normalize_advantages = true;
  double clip_coef = 0.2;
  bool clip_value_loss = true;
  double entropy_coef = 0.01;
  double value_coef = 0.5;
  double max_gradient_norm = 0.5;
  double target_kl = 0.0;              // 0: none; else stop the epochs once approx_kl exceeds it
  bool bootstrap_truncated = false;

  int batch_size() const { return num_envs * num_steps; }
  int minibatch_size() const { return batch_size() / num_minibatches; }
  std::int64_t num_updates() const { return total_steps / batch_size(); }

  void validate() const {
    auto require = [](bool ok, const char* what) {
      if (!ok) throw Error(std::string("invalid PPO config: ") + what);
    };
    require(num_envs > 0 && num_steps > 0, "num_envs and num_steps must be positive");
    require(num_minibatches > 0 && batch_size() % num_minibatches == 0,
            "num_minibatches must be positive and divide num_envs * num_steps");
    require(update_epochs > 0, "update_epochs must be positive");
    require(total_steps >= batch_size(), "total_steps must cover at least one rollout (num_envs * num_steps)");
    require(learning_rate > 0 && std::isfinite(learning_rate), "learning_rate must be positive");
    require(adam_epsilon > 0, "adam_epsilon must be positive");
    require(gamma >= 0 && gamma <= 1 && gae_lambda >= 0 && gae_lambda <= 1, "gamma and gae_lambda must be in [0, 1]");
    require(clip_coef > 0, "clip_coef must be positive");
    require(entropy_coef >= 0 && value_coef >= 0, "loss coefficients must be non-negative");
    require(max_gradient_norm >= 0, "max_gradient_norm must be non-negative (0: no clipping)");
    require(target_kl >= 0, "target_kl must be non-negative (0: none)");
  }
};

struct UpdateEvent {
  std::int64_t step = 0;         // environment steps so far
  std::int64_t update = 0;       // 1-based
  std::int64_t episodes = 0;     // episodes ended so far
  int rollout_episodes = 0;      // episodes ended in this rollout (the ratio's sample)
  double success_ratio = 0.0;    // over them (the previous update's when none ended)
  double episode_return = 0.0;
  double learning_rate = 0.0;
  LossParts loss;                // of the update's last minibatch
  double wall_seconds = 0.0;
};

template <class O>
void notify_update(O& observer, const UpdateEvent& event) {
  if constexpr (requires { observer.on_update(event); }) observer.on_update(event);
}

// Fans PPO's events (on_update, on_progress, on_finish) out to several observers, in order.
template <class... Each>
class Observers {
 public:
  explicit Observers(Each&... observers) : observers_(observers...) {}
  void on_update(const UpdateEvent& event) {
    std::apply([&](auto&... o) { (notify_update(o, event), ...); }, observers_);
  }
  void on_progress(const ProgressEvent& event) {
    std::apply([&](auto&... o) { (algo::notify_progress(o, event), ...); }, observers_);
  }
  void on_finish(const TrainingSummary& summary) {
    std::apply([&](auto&... o) { (algo::notify_finish(o, summary), ...); }, observers_);
  }

 private:
  std::tuple<Each&...> observers_;
};

namespace detail {
template <class Env>
bool succeeded(const Env& env, const env::StepResult<typename Env::Observation>& result) {
  if constexpr (requires { { env.last_step_succeeded() } -> std::convertible_to<bool>; })
    return env.last_step_succeeded();
  else
    return result.terminated;
}
}  // namespace detail

struct Result {
  std::int64_t steps = 0;
  std::int64_t updates = 0;
  std::int64_t episodes = 0;
  double final_success_ratio = 0.0;  // over the last update's episodes
  double wall_seconds = 0.0;
};

// Trains `policy` on num_envs copies of `prototype` (each with its own random stream from rng).
template <env::Environment Env, PpoPolicyFor<Env> Policy, class Observer = NoObserver>
Result train(const Env& prototype, Policy& policy, const Config& config, Rng& rng, Observer&& observer = {}) {
  config.validate();
  using S = typename Policy::Scalar;
  using Action = typename Env::Action;
  using Observation = typename Env::Observation;
  constexpr int obs_dim = Env::obs_dim;
  const auto start_time = std::chrono::steady_clock::now();
  auto seconds = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_time).count(); };

  const int num_envs = config.num_envs;
  const int num_steps = config.num_steps;
  const auto batch = static_cast<std::size_t>(config.batch_size());
  const auto minibatch = static_cast<std::size_t>(config.minibatch_size());

  std::vector<Env> envs(std::size_t(num_envs), prototype);
  std::vector<Rng> env_rngs;
  for (int e = 0; e < num_envs; ++e) env_rngs.push_back(rng.split());
  Rng& policy_rng = rng;
  std::vector<Observation> current(static_cast<std::size_t>(num_envs));
  for (int e = 0; e < num_envs; ++e) current[std::size_t(e)] = envs[std::size_t(e)].reset(env_rngs[std::size_t(e)]);
  std::vector<double> running_return(std::size_t(num_envs), 0.0);

  nn::Adam<S> optimizer(policy.parameters(), nn::AdamConfig{config.learning_rate, 0.9, 0.999, config.adam_epsilon, 0.0});
  const LossCoefficients coefficients{config.clip_coef, config.clip_value_loss, config.entropy_coef, config.value_coef};

  // The rollout, t·E + e.
  Rows<S, obs_dim> observations(static_cast<Eigen::Index>(batch), obs_dim);
  std::vector<Action> actions(batch);
  std::vector<double> log_probs(batch), values(batch), rewards(batch), ended(batch), advantages(batch), returns(batch);
  std::vector<double> next_values(static_cast<std::size_t>(num_envs));
  // One minibatch.
  Rows<S, obs_dim> mb_observations(static_cast<Eigen::Index>(minibatch), obs_dim);
  std::vector<Action> mb_actions(minibatch);
  std::vector<double> mb_old_log_prob(minibatch), mb_old_value(minibatch), mb_advantages(minibatch), mb_returns(minibatch);
  std::vector<double> new_log_prob, new_entropy, new_value;
  std::vector<double> dlog_prob(minibatch), dentropy(minibatch), dvalue(minibatch);
  std::vector<std::size_t> order(batch);

  Result result;
  double last_success = 0.0;
  const std::int64_t num_updates = config.num_updates();
  for (std::int64_t update = 1; update <= num_updates; ++update) {
    double learning_rate = config.learning_rate;
    if (config.anneal_lr) learning_rate *= 1.0 - double(update - 1) / double(num_updates);
    optimizer.set_learning_rate(learning_rate);

    int rollout_episodes = 0, rollout_successes = 0;
    double rollout_return = 0.0;
    for (int t = 0; t < num_steps; ++t) {
      for (int e = 0; e < num_envs; ++e) {
        const auto i = std::size_t(t) * std::size_t(num_envs) + std::size_t(e);
        const auto ei = std::size_t(e);
        for (int d = 0; d < obs_dim; ++d) observations(Eigen::Index(i), d) = S(current[ei][d]);
        const auto sample = policy.act(current[ei], policy_rng);
        actions[i] = sample.action;
        log_probs[i] = sample.log_prob;
        values[i] = sample.value;
        const auto step = envs[ei].step(sample.action);
        ++result.steps;
        double reward = step.reward;
        running_return[ei] += step.reward;
        if (config.bootstrap_truncated && step.truncated && !step.terminated)
          reward += config.gamma * policy.value(step.observation);
        rewards[i] = reward;
        const bool done = step.terminated || step.truncated;
        ended[i] = done ? 1.0 : 0.0;
        if (done) {
          ++rollout_episodes;
          ++result.episodes;
          if (detail::succeeded(envs[ei], step)) ++rollout_successes;
          rollout_return += running_return[ei];
          running_return[ei] = 0.0;
          current[ei] = envs[ei].reset(env_rngs[ei]);
        } else {
          current[ei] = step.observation;
        }
      }
    }
    for (int e = 0; e < num_envs; ++e) next_values[std::size_t(e)] = policy.value(current[std::size_t(e)]);
    compute_gae(rewards, values, ended, next_values, config.gamma, config.gae_lambda, advantages, returns);

    LossParts loss;
    for (std::size_t i = 0; i < batch; ++i) order[i] = i;
    bool stop = false;
    for (int epoch = 0; epoch < config.update_epochs && !stop; ++epoch) {
      for (std::size_t i = batch; i > 1; --i) std::swap(order[i - 1], order[policy_rng.below(i)]);  // Fisher–Yates
      for (std::size_t start = 0; start < batch; start += minibatch) {
        for (std::size_t k = 0; k < minibatch; ++k) {
          const std::size_t i = order[start + k];
          mb_observations.row(Eigen::Index(k)) = observations.row(Eigen::Index(i));
          mb_actions[k] = actions[i];
          mb_old_log_prob[k] = log_probs[i];
          mb_old_value[k] = values[i];
          mb_advantages[k] = advantages[i];
          mb_returns[k] = returns[i];
        }
        if (config.normalize_advantages) normalize_advantages(mb_advantages);
        policy.evaluate(mb_observations, mb_actions, new_log_prob, new_entropy, new_value);
        loss = clipped_loss(new_log_prob, new_entropy, new_value, mb_old_log_prob, mb_old_value, mb_advantages,
                            mb_returns, coefficients, dlog_prob, dentropy, dvalue);
        if (!std::isfinite(loss.total))
          throw Error("PPO loss is not finite at update " + std::to_string(update) + " (policy " +
                      std::to_string(loss.policy) + ", value " + std::to_string(loss.value) + ")");
        policy.parameters().zero_grad();
        policy.backward(dlog_prob, dentropy, dvalue);
        if (config.max_gradient_norm > 0) nn::clip_gradient_norm(policy.parameters(), config.max_gradient_norm);
        optimizer.step(policy.parameters());
      }
      if (config.target_kl > 0 && loss.approx_kl > config.target_kl) stop = true;
    }

    if (rollout_episodes > 0) last_success = double(rollout_successes) / rollout_episodes;
    UpdateEvent event;
    event.step = result.steps;
    event.update = update;
    event.episodes = result.episodes;
    event.rollout_episodes = rollout_episodes;
    event.success_ratio = last_success;
    event.episode_return = rollout_episodes > 0 ? rollout_return / rollout_episodes : 0.0;
    event.learning_rate = learning_rate;
    event.loss = loss;
    event.wall_seconds = seconds();
    notify_update(observer, event);
    ProgressEvent progress;
    progress.step = result.steps;
    progress.total_steps = num_updates * std::int64_t(batch);
    progress.episodes = result.episodes;
    progress.gradient_steps = optimizer.steps();
    progress.loss = loss.total;
    progress.wall_seconds = progress.session_seconds = event.wall_seconds;
    progress.last_success_ratio = last_success;
    notify_progress(observer, progress);
    result.updates = update;
  }
  result.final_success_ratio = last_success;
  result.wall_seconds = seconds();
  return result;
}

}  // namespace gcrl::algo::ppo
