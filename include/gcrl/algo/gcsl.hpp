// GCSL: goal-conditioned supervised learning (Ghosh et al., ICLR 2021). The agent collects
// fixed-length episodes toward sampled goals, keeps them in a FIFO buffer of trajectories,
// and trains π(a | s, g) by maximum likelihood on hindsight-relabelled tuples
// (s_{t_s}, φ(s_{t_g}), a_{t_s}). No reward is used. Defaults are those of the reference
// implementation (SPEC.md, Arc 1).
#pragma once

#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "gcrl/algo/evaluate.hpp"
#include "gcrl/algo/gcsl_policy.hpp"
#include "gcrl/algo/hindsight.hpp"
#include "gcrl/algo/run_state.hpp"
#include "gcrl/algo/training_events.hpp"
#include "gcrl/algo/trajectory_buffer.hpp"
#include "gcrl/core/error.hpp"
#include "gcrl/core/goal_conditioned_batch.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/gradient_clipping.hpp"

namespace gcrl::algo::gcsl {

struct Config {
  std::int64_t total_steps = 200'000;     // environment steps
  int horizon = 50;                        // steps per episode; episodes never end early
  int buffer_capacity = 20'000;            // trajectories
  int batch_size = 256;
  double learning_rate = 5e-4;             // Adam, PyTorch defaults otherwise
  std::int64_t start_policy_steps = 1'000; // updates begin once more than this many steps are collected
  std::int64_t explore_steps = 10'000;     // uniform random actions before this many steps
  int updates_per_episode = 50;            // gradient steps after each episode
  // After the random phase: the argmax (the original GCSL code), or a draw from the softmax
  // (the report's runs). With the MLP on pointmass, argmax collection measured better
  // (docs/results.md): sampled collection leaves greedy fixed points where the no-op wins.
  ActionMode collection = ActionMode::Greedy;
  std::int64_t eval_every = 2'000;
  int eval_episodes = 50;
  double max_gradient_norm = 0.0;          // 0: no clipping

  void validate() const {
    auto require = [](bool ok, const char* what) {
      if (!ok) throw Error(std::string("invalid GCSL config: ") + what);
    };
    require(total_steps > 0, "total_steps must be positive");
    require(horizon >= 2, "horizon must be at least 2");
    require(buffer_capacity > 0, "buffer_capacity must be positive");
    require(batch_size > 0, "batch_size must be positive");
    require(learning_rate > 0 && std::isfinite(learning_rate), "learning_rate must be positive");
    require(start_policy_steps >= 0 && explore_steps >= 0, "step thresholds must be non-negative");
    require(updates_per_episode >= 0, "updates_per_episode must be non-negative");
    require(eval_every > 0, "eval_every must be positive");
    require(eval_episodes > 0, "eval_episodes must be positive");
    require(max_gradient_norm >= 0, "max_gradient_norm must be non-negative");
  }
};

// The metadata "format" of a run checkpoint.
inline constexpr const char* checkpoint_format = "gcrl.gcsl.run";

inline SafetensorsFile open_checkpoint(const std::filesystem::path& path) {
  auto file = SafetensorsFile::load(path);
  if (!file.metadata().count("format") || file.metadata("format") != checkpoint_format)
    throw Error(path.string() + ": not a gcrl GCSL run checkpoint");
  return file;
}

// Loads the weights that act from a run checkpoint into `policy` (the EMA target of a
// TargetNetworkPolicy, else the policy's own), to evaluate or deploy it; returns the
// checkpoint's step. A checkpoint of another model is refused with the policy unchanged.
template <class Policy>
std::int64_t load_acting_weights(const std::filesystem::path& path, Policy& policy) {
  auto file = open_checkpoint(path);
  if constexpr (requires { policy.target_parameters(); })
    nn::commit_parameters(policy.target_parameters(), nn::stage_parameters(file, policy.target_parameters(), "target."));
  else
    nn::commit_parameters(policy.parameters(), nn::stage_parameters(file, policy.parameters(), "policy."));
  return file.read_vector<std::int64_t>("counters").at(0);
}

// Everything a run owns besides the environment and the policy: the buffer, the
// optimizer, the random streams and the counters. save() and load() make a checkpoint of
// all of it (with the policy's weights), so a resumed run continues exactly.
template <env::DiscreteGoalEnv Env, GcslPolicyFor<Env> Policy>
class Run {
 public:
  using S = typename Policy::Scalar;
  static constexpr int format_version = 1;

  Run(Policy& policy, const Config& config, Rng& rng)
      : policy_(policy), config_(config), rng_(rng), evaluation_rng_(rng.split()),
        buffer_(config.buffer_capacity, config.horizon),
        optimizer_(policy.parameters(), nn::AdamConfig{config.learning_rate, 0.9, 0.999, 1e-8, 0.0}) {}

  std::int64_t step = 0;
  std::int64_t episodes = 0;
  std::int64_t gradient_steps = 0;
  std::int64_t next_evaluation = 0;
  RunClock clock;
  double loss_sum = 0.0;             // since the previous evaluation
  std::int64_t loss_count = 0;
  // What the training batches predicted since the previous evaluation: sums over
  // `prediction_count` gradient steps of each batch's distinct actions and top-action share.
  double distinct_predictions_sum = 0.0;
  double top_prediction_share_sum = 0.0;
  std::int64_t prediction_count = 0;

  template <int NumActions>
  void count_predictions(const PredictedActions<NumActions>& predicted) {
    distinct_predictions_sum += predicted.distinct();
    top_prediction_share_sum += predicted.top_share();
    ++prediction_count;
  }
  // The interval's means (0 before any update), and a fresh interval.
  double mean_distinct_predictions() const {
    return prediction_count ? distinct_predictions_sum / double(prediction_count) : 0.0;
  }
  double mean_top_prediction_share() const {
    return prediction_count ? top_prediction_share_sum / double(prediction_count) : 0.0;
  }
  void begin_interval() {
    loss_sum = distinct_predictions_sum = top_prediction_share_sum = 0.0;
    loss_count = prediction_count = 0;
  }

  Rng& rng() { return rng_; }
  Rng& evaluation_rng() { return evaluation_rng_; }
  TrajectoryBuffer<Env::obs_dim>& buffer() { return buffer_; }
  nn::Adam<S>& optimizer() { return optimizer_; }

  void save(const std::filesystem::path& path) const {
    SafetensorsWriter writer;
    writer.add_metadata("format", checkpoint_format);
    writer.add_metadata("format_version", std::to_string(format_version));
    nn::write_parameters(writer, policy_.parameters(), "policy.");
    writer.add("optimizer.first_moment", {std::int64_t(optimizer_.first_moment().size())}, optimizer_.first_moment());
    writer.add("optimizer.second_moment", {std::int64_t(optimizer_.second_moment().size())},
               optimizer_.second_moment());
    if constexpr (has_target) nn::write_parameters(writer, policy_.target_parameters(), "target.");
    if constexpr (has_dropout_streams) {
      const auto words = dropout_stream_words();
      writer.add("policy_rng", {std::int64_t(words.size())}, words);
    }
    buffer_.write(writer, "buffer.");
    write_rngs(writer, rng_, evaluation_rng_);
    writer.add("counters", {7}, std::vector<std::int64_t>{step, episodes, gradient_steps, next_evaluation,
                                                          optimizer_.steps(), loss_count, prediction_count});
    writer.add("reals", {4}, std::vector<double>{clock.wall_seconds(), loss_sum, distinct_predictions_sum,
                                                 top_prediction_share_sum});
    writer.add("config", {4}, std::vector<std::int64_t>{config_.horizon, config_.buffer_capacity, config_.batch_size,
                                                        Policy::num_actions});
    writer.save(path);
  }

  // Restores a run saved by save(); refuses a checkpoint of another configuration or model
  // without changing anything.
  void load(const std::filesystem::path& path) {
    auto file = open_checkpoint(path);
    const auto config = file.read_vector<std::int64_t>("config");
    if (config.size() != 4 || config[0] != config_.horizon || config[1] != config_.buffer_capacity)
      throw Error(path.string() + ": the checkpoint's horizon / buffer capacity differ from this run's config");
    // Read into staging copies first: a refused checkpoint changes nothing.
    const auto parameters = nn::stage_parameters(file, policy_.parameters(), "policy.");
    std::vector<S> target;
    if constexpr (has_target) target = nn::stage_parameters(file, policy_.target_parameters(), "target.");
    std::vector<std::uint64_t> dropout_words;
    if constexpr (has_dropout_streams) {
      dropout_words = file.read_vector<std::uint64_t>("policy_rng");
      if (dropout_words.size() != dropout_stream_words().size())
        throw Error(path.string() + ": the checkpoint's dropout streams do not fit this policy");
    }
    const auto n = std::int64_t(optimizer_.first_moment().size());
    std::vector<S> first(static_cast<std::size_t>(n)), second(static_cast<std::size_t>(n));
    file.read("optimizer.first_moment", {n}, std::span<S>(first));
    file.read("optimizer.second_moment", {n}, std::span<S>(second));
    TrajectoryBuffer<Env::obs_dim> buffer(config_.buffer_capacity, config_.horizon);
    buffer.read(file, "buffer.");
    const auto rngs = read_rngs(file);
    const auto counters = file.read_vector<std::int64_t>("counters");
    const auto reals = file.read_vector<double>("reals");
    // Checkpoints from before the prediction statistics have 6 counters and 2 reals; their
    // interval's statistics start from this resume.
    const bool older = counters.size() == 6 && reals.size() == 2;
    if (!older && (counters.size() != 7 || reals.size() != 4))
      throw Error(path.string() + ": malformed run state");
    file.require_all_consumed();

    nn::commit_parameters(policy_.parameters(), parameters);
    if constexpr (has_target) nn::commit_parameters(policy_.target_parameters(), target);
    if constexpr (has_dropout_streams) {
      std::size_t i = 0;
      policy_.for_each_rng([&](Rng& stream) {
        stream.set_state({dropout_words[i], dropout_words[i + 1], dropout_words[i + 2], dropout_words[i + 3]});
        i += 4;
      });
    }
    optimizer_.first_moment() = std::move(first);
    optimizer_.second_moment() = std::move(second);
    optimizer_.set_steps(counters[4]);
    buffer_ = std::move(buffer);
    rng_.set_state(rngs[0]);
    evaluation_rng_.set_state(rngs[1]);
    step = counters[0];
    episodes = counters[1];
    gradient_steps = counters[2];
    next_evaluation = counters[3];
    loss_count = counters[5];
    clock.seconds_before = reals[0];
    loss_sum = reals[1];
    prediction_count = older ? 0 : counters[6];
    distinct_predictions_sum = older ? 0.0 : reals[2];
    top_prediction_share_sum = older ? 0.0 : reals[3];
  }


 private:
  // A policy with an acting copy (TGT) and with dropout streams has both in its checkpoints.
  static constexpr bool has_target = requires(Policy& p) { p.target_parameters(); };
  static constexpr bool has_dropout_streams = requires(Policy& p) { p.for_each_rng([](Rng&) {}); };

  std::vector<std::uint64_t> dropout_stream_words() const {
    std::vector<std::uint64_t> words;
    if constexpr (has_dropout_streams)
      policy_.for_each_rng([&](Rng& stream) {
        for (auto word : stream.state()) words.push_back(word);
      });
    return words;
  }

  Policy& policy_;
  Config config_;
  Rng& rng_;
  Rng evaluation_rng_;
  TrajectoryBuffer<Env::obs_dim> buffer_;
  nn::Adam<S> optimizer_;
};

// Trains `policy` on `env` from scratch, or continues the run saved at `resume_from`.
// Reports progress, evaluations (with the run state, for checkpoint writers) and a summary
// to `observer`. Throws gcrl::Error on an invalid config, a refused checkpoint, or a
// non-finite loss (naming the step; checkpoints already written are kept).
template <env::DiscreteGoalEnv Env, GcslPolicyFor<Env> Policy, class Observer = NoObserver>
TrainingSummary train(Env& env, Policy& policy, const Config& config, Rng& rng, Observer&& observer = {},
                      const std::filesystem::path& resume_from = {}) {
  config.validate();
  using S = typename Policy::Scalar;
  Run<Env, Policy> run(policy, config, rng);
  if (!resume_from.empty()) run.load(resume_from);
  const std::int64_t session_start_step = run.step;

  GoalConditionedBatch<S, Env::obs_dim, Env::goal_dim> batch;
  std::vector<float> states(std::size_t(config.horizon) * Env::obs_dim);
  std::vector<int> actions(std::size_t(config.horizon));
  double last_success = -1.0;
  double training_seconds = 0.0;
  std::int64_t session_gradient_steps = 0;

  auto evaluate_now = [&] {
    const auto result = evaluate(env, policy, config.eval_episodes, config.horizon, run.evaluation_rng());
    EvaluationEvent event{run.step,
                          run.gradient_steps,
                          result,
                          run.loss_count ? run.loss_sum / double(run.loss_count) : 0.0,
                          run.clock.wall_seconds(),
                          Env::num_actions,
                          run.mean_distinct_predictions(),
                          run.mean_top_prediction_share()};
    run.begin_interval();
    run.next_evaluation = run.step + config.eval_every;
    last_success = result.success_ratio;
    notify_evaluation(observer, event, run);
    return result;
  };

  EvaluationResult latest;
  if (resume_from.empty()) latest = evaluate_now();

  while (run.step < config.total_steps) {
    // Collect one episode toward a freshly sampled goal.
    const auto goal = env.sample_goal(run.rng());
    auto observation = env.reset(run.rng());
    policy.reset_episode();
    for (int t = 0; t < config.horizon; ++t) {
      for (int i = 0; i < Env::obs_dim; ++i) states[std::size_t(t * Env::obs_dim + i)] = float(observation[i]);
      const int action = run.step < config.explore_steps
                             ? static_cast<int>(run.rng().below(Env::num_actions))
                             : policy.act(observation, goal, config.collection, run.rng());
      actions[std::size_t(t)] = action;
      observation = env.step(action).observation;
      ++run.step;
    }
    run.buffer().add(states, actions);
    ++run.episodes;

    // Then train on relabelled samples from everything collected so far.
    double episode_loss = 0.0;
    if (run.step > config.start_policy_steps && config.updates_per_episode > 0) {
      const auto started = std::chrono::steady_clock::now();
      for (int u = 0; u < config.updates_per_episode; ++u) {
        sample_hindsight_batch<Env>(run.buffer(), config.batch_size, Policy::needs_trajectories, run.rng(), batch);
        policy.parameters().zero_grad();
        const double loss = double(policy.accumulate_gradients(batch));
        ++run.gradient_steps;
        if (!std::isfinite(loss))
          throw Error("non-finite training loss (" + std::to_string(loss) + ") at gradient step " +
                      std::to_string(run.gradient_steps) + ", environment step " + std::to_string(run.step) +
                      "; training stopped, earlier checkpoints are kept");
        if (config.max_gradient_norm > 0) nn::clip_gradient_norm(policy.parameters(), config.max_gradient_norm);
        run.optimizer().step(policy.parameters());
        if constexpr (requires { policy.after_optimizer_step(); }) policy.after_optimizer_step();
        episode_loss += loss;
        run.loss_sum += loss;
        ++run.loss_count;
        run.count_predictions(policy.batch_predictions());
      }
      episode_loss /= config.updates_per_episode;
      training_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
      session_gradient_steps += config.updates_per_episode;
    }

    notify_progress(observer, ProgressEvent{run.step, config.total_steps, run.episodes, run.gradient_steps,
                                            episode_loss, run.clock.wall_seconds(), run.clock.session_seconds(),
                                            session_start_step, last_success});
    if (run.step >= run.next_evaluation || run.step >= config.total_steps) latest = evaluate_now();
  }
  if (latest.episodes == 0) latest = evaluate_now();  // resumed a run that had already finished

  TrainingSummary summary;
  summary.env = env.name();
  summary.steps = run.step;
  summary.gradient_steps = run.gradient_steps;
  summary.final_evaluation = latest;
  summary.wall_seconds = run.clock.wall_seconds();
  summary.train_steps_per_second = training_seconds > 0 ? double(session_gradient_steps) / training_seconds : 0.0;
  const double session = run.clock.session_seconds();
  summary.env_steps_per_second = session > 0 ? double(run.step - session_start_step) / session : 0.0;
  notify_finish(observer, summary);
  return summary;
}

}  // namespace gcrl::algo::gcsl
