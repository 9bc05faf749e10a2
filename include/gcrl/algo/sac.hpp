// SAC's training loop (Haarnoja et al. 2018; cleanRL's sac_continuous_action.py): one
// environment, a transition replay buffer (algo/replay_buffer.hpp) and a learner that it
// reaches only through sac::AgentFor (algo/sac_agent_concept.hpp); nn::SacAgent
// (nn/sac_agent.hpp) is the one this library provides. For the first warmup_steps steps the
// actions are uniform in the box and nothing is learned; after that the agent acts by sampling
// its policy and makes updates_per_step updates per environment step, each on a uniform batch
// from the buffer. Every eval_every steps the deterministic policy tanh(μ(s)) runs
// eval_episodes episodes on a copy of the environment, and the mean return is reported.
//
//   #include "gcrl/sac.hpp"   // this loop and nn::SacAgent together
//   gcrl::algo::sac::SacConfig config;
//   gcrl::sac::AgentOf<Env> agent(config, rng);  // = nn::SacAgent<float, Env::obs_dim, Env::action_dim, 256>
//   auto result = gcrl::algo::sac::train(env, agent, config, rng, observer);
//
// SacConfig is the learner's SacAgentConfig (core/sac_agent_types.hpp: learning rates, γ, τ,
// α, batch size) extended by the loop's own settings; the agent takes it as its base.
//
// The observer gets, each when it offers the member (no virtual calls):
//   on_episode(EpisodeEvent)                       each training episode's return and length
//   on_progress(algo::ProgressEvent)               at each episode's end (the progress bar's event)
//   on_evaluation(EvaluationEvent, const Run&)     after each evaluation; run.save(path) writes a checkpoint
//   on_finish(Result)
// Terminal handling follows Gymnasium: a `terminated` step stores mask 0 (no value after it),
// a `truncated` one bootstraps through V(s') like any other; either ends the episode.
//
// Checkpoints (Run::save / train's resume_from, safetensors; the agent writes its own part,
// nn::SacAgent through nn/checkpoint.hpp): the agent's networks ("actor.trunk.0.weight", "actor.mean.bias", "critic.q2.4.weight", ...), the
// target critics ("target.q1.0.weight", ...), "log_alpha", and all three optimizers' moments
// and step counts ("critic_optimizer.first_moment", ...),
// the random streams and the counters, and, unless checkpoint_replay_buffer is false, the
// replay buffer's filled rows. What it cannot hold is the environment's state mid-episode: a
// resumed run starts a fresh episode. Resumed at an episode boundary with its buffer, a run
// continues exactly as the uninterrupted one would (the tests check it bit for bit); resumed
// without its buffer, it refills one before updating again (updates need batch_size rows).
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <concepts>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <tuple>
#include <vector>

#include "gcrl/algo/replay_buffer.hpp"
#include "gcrl/algo/run_state.hpp"
#include "gcrl/algo/sac_agent_concept.hpp"
#include "gcrl/algo/training_events.hpp"
#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/sac_agent_types.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/env/environment.hpp"

namespace gcrl::algo::sac {

// The learner's settings (SacAgentConfig: learning rates, Adam ε, γ, τ, α, batch size) and the
// loop's. The agent is built from, and configured with, the SacAgentConfig part.
struct SacConfig : SacAgentConfig {
  std::int64_t total_steps = 1'000'000;      // environment steps
  std::int64_t warmup_steps = 10'000;        // uniform random actions, and no updates, before this
  std::int64_t buffer_capacity = 1'000'000;  // transitions
  int updates_per_step = 1;                  // gradient updates per environment step after warm-up
  std::int64_t eval_every = 5'000;           // environment steps between evaluations
  int eval_episodes = 10;                    // deterministic (mean-action) episodes per evaluation
  int max_eval_episode_steps = 10'000;       // cuts an evaluation episode the environment never ends
  bool checkpoint_replay_buffer = true;      // save the buffer with the run (large: ~170 B a row)

  // The learner's settings (SacAgentConfig::validate), then the loop's.
  void validate() const {
    SacAgentConfig::validate();
    auto require = [](bool ok, const char* field, const char* rule, auto found) {
      sac_detail::require_setting(ok, "SAC config", field, rule, found);
    };
    require(total_steps > 0, "total_steps", "must be positive", total_steps);
    require(warmup_steps >= 0, "warmup_steps", "must be non-negative", warmup_steps);
    require(buffer_capacity > 0, "buffer_capacity", "must be positive", buffer_capacity);
    require(batch_size <= buffer_capacity, "batch_size", "must not exceed buffer_capacity", batch_size);
    require(updates_per_step >= 0, "updates_per_step", "must be non-negative", updates_per_step);
    require(eval_every > 0, "eval_every", "must be positive", eval_every);
    require(eval_episodes >= 0, "eval_episodes", "must be non-negative", eval_episodes);
    require(max_eval_episode_steps > 0, "max_eval_episode_steps", "must be positive", max_eval_episode_steps);
  }
};

struct EpisodeEvent {
  std::int64_t step = 0;      // environment steps so far
  std::int64_t episode = 0;   // 1-based
  double episode_return = 0.0;
  int length = 0;
  bool terminated = false;    // false: truncated
};

struct Evaluation {
  double mean_return = 0.0;
  double std_return = 0.0;    // population standard deviation over the episodes
  double mean_length = 0.0;
  int episodes = 0;
};

struct EvaluationEvent {
  std::int64_t step = 0;
  std::int64_t gradient_steps = 0;
  Evaluation result;
  UpdateStats last_update;    // of the latest update (zeros before the first)
  double wall_seconds = 0.0;
};

struct Result {
  std::int64_t steps = 0;
  std::int64_t episodes = 0;
  std::int64_t gradient_steps = 0;
  Evaluation final_evaluation;
  double wall_seconds = 0.0;
  double updates_per_second = 0.0;  // of this session's update time
};

template <class O>
void notify_episode(O& observer, const EpisodeEvent& event) {
  if constexpr (requires { observer.on_episode(event); }) observer.on_episode(event);
}
template <class O, class State>
void notify_evaluation(O& observer, const EvaluationEvent& event, const State& state) {
  if constexpr (requires { observer.on_evaluation(event, state); }) observer.on_evaluation(event, state);
}
template <class O>
void notify_finish(O& observer, const Result& result) {
  if constexpr (requires { observer.on_finish(result); }) observer.on_finish(result);
}

// Fans SAC's events out to several observers, in order.
template <class... Each>
class Observers {
 public:
  explicit Observers(Each&... observers) : observers_(observers...) {}
  void on_episode(const EpisodeEvent& event) {
    std::apply([&](auto&... o) { (notify_episode(o, event), ...); }, observers_);
  }
  void on_progress(const ProgressEvent& event) {
    std::apply([&](auto&... o) { (algo::notify_progress(o, event), ...); }, observers_);
  }
  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State& state) {
    std::apply([&](auto&... o) { (sac::notify_evaluation(o, event, state), ...); }, observers_);
  }
  void on_finish(const Result& result) {
    std::apply([&](auto&... o) { (sac::notify_finish(o, result), ...); }, observers_);
  }

 private:
  std::tuple<Each&...> observers_;
};

// [−1, 1]^A (the agent's squashed actions) → the environment's box.
template <env::ContinuousActions Env>
typename Env::Action to_env_action(const typename Env::Action& squashed) {
  constexpr double scale = (Env::action_high - Env::action_low) / 2.0;
  constexpr double offset = (Env::action_high + Env::action_low) / 2.0;
  return (squashed.array() * scale + offset).matrix();
}

namespace detail {
// Episodes until terminated, truncated or max_steps; choose(observation) gives the squashed action.
template <class Env, class Choose>
Evaluation run_episodes(Env& env, int episodes, int max_steps, Rng& rng, Choose&& choose) {
  Evaluation result;
  double sum = 0.0, square_sum = 0.0, length_sum = 0.0;
  for (int e = 0; e < episodes; ++e) {
    auto observation = env.reset(rng);
    double episode_return = 0.0;
    int length = 0;
    while (length < max_steps) {
      const auto step = env.step(to_env_action<Env>(choose(observation)));
      episode_return += step.reward;
      ++length;
      if (step.terminated || step.truncated) break;
      observation = step.observation;
    }
    sum += episode_return;
    square_sum += episode_return * episode_return;
    length_sum += length;
  }
  result.episodes = episodes;
  if (episodes > 0) {
    result.mean_return = sum / episodes;
    result.std_return = std::sqrt(std::max(0.0, square_sum / episodes - result.mean_return * result.mean_return));
    result.mean_length = length_sum / episodes;
  }
  return result;
}
}  // namespace detail

// The deterministic policy tanh(μ(s)); `rng` draws only the environment's starts.
template <env::Environment Env, AgentFor<Env> Agent>
Evaluation evaluate(Env& env, Agent& agent, int episodes, int max_steps, Rng& rng) {
  return detail::run_episodes(env, episodes, max_steps, rng,
                              [&](const auto& observation) { return agent.deterministic_action(observation); });
}

// Uniform random actions in the box: the baseline to beat.
template <env::Environment Env>
  requires env::ContinuousActions<Env>
Evaluation evaluate_random(Env& env, int episodes, int max_steps, Rng& rng) {
  return detail::run_episodes(env, episodes, max_steps, rng, [&](const auto&) {
    typename Env::Action action;
    for (int j = 0; j < Env::action_dim; ++j) action[j] = rng.uniform(-1.0, 1.0);
    return action;
  });
}

// Everything a run owns besides the environment and the agent's own state: the buffer, the
// random streams and the counters. save() and load() checkpoint all of it with the agent.
template <env::Environment Env, AgentFor<Env> Agent>
class Run {
 public:
  using S = typename Agent::Scalar;
  using Buffer = ReplayBuffer<S, Env::obs_dim, Env::action_dim>;
  static constexpr int format_version = 1;

  Run(Agent& agent, const SacConfig& config, Rng& rng)
      : agent_(agent), config_(config), rng_(rng), evaluation_rng_(rng.split()), buffer_(config.buffer_capacity) {}

  std::int64_t step = 0;
  std::int64_t episodes = 0;
  std::int64_t gradient_steps = 0;
  std::int64_t next_evaluation = 0;
  RunClock clock;

  Agent& agent() { return agent_; }
  Rng& rng() { return rng_; }
  Rng& evaluation_rng() { return evaluation_rng_; }
  Buffer& buffer() { return buffer_; }
  const Buffer& buffer() const { return buffer_; }

  void save(const std::filesystem::path& path) const {
    SafetensorsWriter writer;
    writer.add_metadata("format", "gcrl.sac.run");
    writer.add_metadata("format_version", std::to_string(format_version));
    writer.add_metadata("replay_buffer", config_.checkpoint_replay_buffer ? "included" : "omitted");
    agent_.write(writer);
    if (config_.checkpoint_replay_buffer) buffer_.write(writer, "buffer.");
    write_rngs(writer, rng_, evaluation_rng_);
    writer.add("counters", {4}, std::vector<std::int64_t>{step, episodes, gradient_steps, next_evaluation});
    writer.add("wall_seconds", {1}, std::vector<double>{clock.wall_seconds()});
    writer.save(path);
  }

  // Restores a run saved by save(); refuses a checkpoint of another agent or buffer capacity
  // without changing anything. Without a stored buffer, the buffer starts empty.
  void load(const std::filesystem::path& path) {
    auto file = SafetensorsFile::load(path);
    if (!file.metadata().count("format") || file.metadata("format") != "gcrl.sac.run")
      throw Error(path.string() + ": not a gcrl SAC run checkpoint");
    if (file.metadata("format_version") != std::to_string(format_version))
      throw Error(path.string() + ": SAC checkpoint format version " + file.metadata("format_version") +
                  ", this build reads " + std::to_string(format_version));
    auto staged = agent_.stage(file);
    std::optional<Buffer> buffer;
    if (file.contains("buffer.cursor")) {
      buffer.emplace(config_.buffer_capacity);
      buffer->read(file, "buffer.");
    }
    const auto rngs = read_rngs(file);
    const auto counters = file.read_vector<std::int64_t>("counters");
    const auto reals = file.read_vector<double>("wall_seconds");
    if (counters.size() != 4 || reals.size() != 1)
      throw Error(path.string() + ": malformed SAC run state (counters or wall_seconds)");
    file.require_all_consumed();

    agent_.commit(std::move(staged));
    if (buffer) {
      buffer_ = std::move(*buffer);
    } else {
      buffer_.clear();
    }
    rng_.set_state(rngs[0]);
    evaluation_rng_.set_state(rngs[1]);
    step = counters[0];
    episodes = counters[1];
    gradient_steps = counters[2];
    next_evaluation = counters[3];
    clock.seconds_before = reals[0];
  }

 private:
  Agent& agent_;
  SacConfig config_;
  Rng& rng_;
  Rng evaluation_rng_;
  Buffer buffer_;
};

// Trains `agent` on `env` from scratch, or continues the run saved at `resume_from`. The
// config's learning settings (its SacAgentConfig part) replace the agent's (agent.configure). Throws gcrl::Error on an
// invalid config, a refused checkpoint, or a non-finite loss (naming the step).
template <env::Environment Env, AgentFor<Env> Agent, class Observer = NoObserver>
  requires std::copy_constructible<Env>
Result train(Env& env, Agent& agent, const SacConfig& config, Rng& rng, Observer&& observer = {},
             const std::filesystem::path& resume_from = {}) {
  config.validate();
  agent.configure(config);
  Run<Env, Agent> run(agent, config, rng);
  if (!resume_from.empty()) run.load(resume_from);
  const std::int64_t session_start_step = run.step;
  Env evaluation_env = env;  // evaluations never disturb the training episode
  typename Agent::Batch batch;
  batch.resize(config.batch_size);

  UpdateStats last_update;
  std::optional<Evaluation> latest;
  double update_seconds = 0.0;
  std::int64_t session_updates = 0;
  double loss_sum = 0.0;  // critic losses since the last progress event
  std::int64_t loss_count = 0;

  auto evaluate_now = [&] {
    const auto result = evaluate(evaluation_env, agent, config.eval_episodes, config.max_eval_episode_steps,
                                 run.evaluation_rng());
    run.next_evaluation = run.step + config.eval_every;
    latest = result;
    notify_evaluation(observer, EvaluationEvent{run.step, run.gradient_steps, result, last_update, run.clock.wall_seconds()},
                      run);
  };
  if (resume_from.empty()) evaluate_now();

  typename Env::Observation observation;
  bool needs_reset = true;  // a resumed run, too, starts a fresh episode
  double episode_return = 0.0;
  int episode_length = 0;
  while (run.step < config.total_steps) {
    if (needs_reset) {
      observation = env.reset(run.rng());
      episode_return = 0.0;
      episode_length = 0;
      needs_reset = false;
    }
    typename Env::Action action;
    if (run.step < config.warmup_steps) {
      for (int j = 0; j < Env::action_dim; ++j) action[j] = run.rng().uniform(-1.0, 1.0);
    } else {
      action = agent.act(observation, run.rng());
    }
    const auto step = env.step(to_env_action<Env>(action));
    run.buffer().add(observation, action, step.reward, step.observation, step.terminated);
    ++run.step;
    episode_return += step.reward;
    ++episode_length;
    if (step.terminated || step.truncated) {
      ++run.episodes;
      needs_reset = true;
      notify_episode(observer, EpisodeEvent{run.step, run.episodes, episode_return, episode_length, step.terminated});
      notify_progress(observer, ProgressEvent{run.step, config.total_steps, run.episodes, run.gradient_steps,
                                              loss_count ? loss_sum / double(loss_count) : 0.0, run.clock.wall_seconds(),
                                              run.clock.session_seconds(), session_start_step, -1.0});
      loss_sum = 0.0;
      loss_count = 0;
    } else {
      observation = step.observation;
    }

    if (run.step > config.warmup_steps && run.buffer().size() >= config.batch_size) {
      const auto started = std::chrono::steady_clock::now();
      for (int u = 0; u < config.updates_per_step; ++u) {
        run.buffer().sample(config.batch_size, run.rng(), batch);
        last_update = agent.update(batch, run.rng());
        ++run.gradient_steps;
        if (!std::isfinite(last_update.critic_loss) || !std::isfinite(last_update.actor_loss))
          throw Error("SAC loss is not finite (critic " + std::to_string(last_update.critic_loss) + ", actor " +
                      std::to_string(last_update.actor_loss) + ") at gradient step " +
                      std::to_string(run.gradient_steps) + ", environment step " + std::to_string(run.step) +
                      "; training stopped, earlier checkpoints are kept");
        loss_sum += last_update.critic_loss;
        ++loss_count;
      }
      update_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
      session_updates += config.updates_per_step;
    }

    if (run.step >= run.next_evaluation || run.step >= config.total_steps) evaluate_now();
  }
  if (!latest) evaluate_now();  // resumed a run that had already finished

  Result result;
  result.steps = run.step;
  result.episodes = run.episodes;
  result.gradient_steps = run.gradient_steps;
  result.final_evaluation = *latest;
  result.wall_seconds = run.clock.wall_seconds();
  result.updates_per_second = update_seconds > 0 ? double(session_updates) / update_seconds : 0.0;
  notify_finish(observer, result);
  return result;
}

}  // namespace gcrl::algo::sac
