// SAC: the tanh-squashed Gaussian's log-probability (value and gradients), the actor, critic and
// α losses' gradients against finite differences (double), the targets' terminal handling, the
// EMA of the target critics, the critics' independence of the actor step, the replay buffer, a
// bit-exact resume from a checkpoint, config validation, and fixed-seed runs that must learn
// far better than a random policy: a small continuous control task, and MuJoCo's HalfCheetah.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <numbers>
#include <set>
#include <string>
#include <type_traits>
#include <vector>

#include "../gradient_check.hpp"
#include "gcrl/env/half_cheetah.hpp"
#include "gcrl/sac.hpp"

namespace {

using gcrl::Rng;
using gcrl::Rows;
using gcrl::nn::SacAgent;
namespace sac = gcrl::algo::sac;

// A point on [−1, 1] moves by 0.1·a per step (a ∈ [−1, 1]) toward a target given in the
// observation (x, target); reward −|x − target|; 50-step episodes, truncated, never terminated.
struct PointToTarget {
  static constexpr int obs_dim = 2;
  static constexpr int action_dim = 1;
  static constexpr double action_low = -1.0;
  static constexpr double action_high = 1.0;
  static constexpr int horizon = 50;
  using Observation = gcrl::Vec<double, 2>;
  using Action = gcrl::Vec<double, 1>;
  double x = 0.0, target = 0.0;
  int elapsed = 0;
  Observation reset(Rng& rng) {
    x = rng.uniform(-1.0, 1.0);
    target = rng.uniform(-1.0, 1.0);
    elapsed = 0;
    return Observation(x, target);
  }
  gcrl::env::StepResult<Observation> step(const Action& action) {
    x = std::clamp(x + 0.1 * std::clamp(action[0], action_low, action_high), -1.0, 1.0);
    ++elapsed;
    return {Observation(x, target), -std::abs(x - target), false, elapsed >= horizon};
  }
};
static_assert(gcrl::env::Environment<PointToTarget>);
static_assert(sac::AgentFor<SacAgent<float, 2, 1, 32>, PointToTarget>);
static_assert(std::is_same_v<gcrl::sac::AgentOf<PointToTarget>, SacAgent<float, 2, 1, 256, 256>>);

template <int D>
Rows<double, D> random_rows(int rows, Rng& rng, double scale = 1.0) {
  Rows<double, D> x(rows, D);
  for (int i = 0; i < x.size(); ++i) x.data()[i] = scale * rng.normal();
  return x;
}

// A small double agent whose α is not 1 and whose log-stds span a range.
using SmallAgent = SacAgent<double, 3, 2, 8, 8>;
gcrl::nn::SacAgentConfig small_config() {
  gcrl::nn::SacAgentConfig config;
  config.batch_size = 6;
  config.initial_alpha = 0.3;
  config.gamma = 0.9;
  return config;
}

gcrl::TransitionBatch<double, 3, 2> random_batch(int rows, Rng& rng) {
  gcrl::TransitionBatch<double, 3, 2> batch;
  batch.resize(rows);
  batch.observations = random_rows<3>(rows, rng);
  for (int i = 0; i < batch.actions.size(); ++i) batch.actions.data()[i] = rng.uniform(-0.99, 0.99);
  batch.rewards = random_rows<1>(rows, rng);
  batch.next_observations = random_rows<3>(rows, rng);
  for (int r = 0; r < rows; ++r) batch.bootstrap(r, 0) = r % 3 == 0 ? 0.0 : 1.0;
  return batch;
}

std::vector<double> values_of(const gcrl::ParameterArena<double>& arena) {
  return {arena.values().begin(), arena.values().end()};
}

}  // namespace

TEST_CASE("sac tanh-Gaussian: log-probability, stable form, and gradients (double)") {
  using Squash = gcrl::nn::TanhGaussian<double, 3>;
  Rng rng(11);
  constexpr int rows = 5;
  Rows<double, 3> mean = random_rows<3>(rows, rng), raw_log_std = random_rows<3>(rows, rng, 0.7),
                  noise = random_rows<3>(rows, rng);
  raw_log_std(1, 0) = 3.5;    // clamped to 2: no gradient
  raw_log_std(2, 1) = -25.0;  // clamped to −20
  Squash::Cache cache;
  Squash::forward(mean, raw_log_std, noise, cache);

  SUBCASE("the log-density of the squashed sample, term by term") {
    for (int r = 0; r < rows; ++r) {
      double expected = 0.0;
      for (int j = 0; j < 3; ++j) {
        const double log_std = std::clamp(raw_log_std(r, j), -20.0, 2.0);
        const double u = mean(r, j) + std::exp(log_std) * noise(r, j);
        CHECK(cache.action(r, j) == doctest::Approx(std::tanh(u)).epsilon(1e-14));
        // The density of a = tanh(u): N(u; μ, σ) / (1 − a²), with 1 − tanh²u = 1 / cosh²u
        // (1 − a² itself cancels to a few digits at |u| ≈ 10), and (u − μ)/σ = ε (which
        // (u − μ)/σ would compute to 1e-7 only, at σ = e⁻²⁰).
        const double z = noise(r, j);
        expected += -0.5 * z * z - log_std - 0.5 * std::log(2 * std::numbers::pi) + 2 * std::log(std::cosh(u));
      }
      CHECK(cache.log_prob(r, 0) == doctest::Approx(expected).epsilon(1e-9));
    }
  }

  SUBCASE("finite where log(1 − tanh²u) underflows") {
    Rows<double, 3> big_mean(2, 3), zero(2, 3);
    big_mean << 30.0, -30.0, 400.0, -400.0, 19.0, 0.0;
    zero.setZero();
    Squash::Cache far;
    Squash::forward(big_mean, zero, zero, far);
    CHECK(std::isfinite(far.log_prob(0, 0)));
    CHECK(std::isfinite(far.log_prob(1, 0)));
    // σ = 1, ε = 0, so u = μ; log(1 − tanh²u) → 2(log 2 − |u|) for large |u|.
    auto term = [](double u) { return -0.5 * std::log(2 * std::numbers::pi) - 2 * (std::log(2.0) - std::abs(u)); };
    CHECK(far.log_prob(0, 0) == doctest::Approx(term(30.0) + term(-30.0) + term(400.0)).epsilon(1e-12));
    CHECK(far.log_prob(1, 0) ==
          doctest::Approx(term(-400.0) + term(19.0) - 0.5 * std::log(2 * std::numbers::pi)).epsilon(1e-12));
    gcrl::Rows<float, 1> fmean(1, 1), fzero(1, 1);
    fmean(0, 0) = 60.0f;
    fzero(0, 0) = 0.0f;
    gcrl::nn::TanhGaussian<float, 1>::Cache fcache;
    gcrl::nn::TanhGaussian<float, 1>::forward(fmean, fzero, fzero, fcache);
    CHECK(std::isfinite(fcache.log_prob(0, 0)));  // float tanh(60) is exactly 1: the naive form is +inf
  }

  SUBCASE("gradients w.r.t. the mean and the log-std, through the reparameterised sample") {
    // J = Σ w_a ⊙ a + Σ w_lp · log π, with the noise held fixed.
    const Rows<double, 3> w_action = random_rows<3>(rows, rng);
    const Rows<double, 1> w_log_prob = random_rows<1>(rows, rng);
    auto objective = [&] {
      Squash::Cache c;
      Squash::forward(mean, raw_log_std, noise, c);
      return (c.action.array() * w_action.array()).sum() + (c.log_prob.array() * w_log_prob.array()).sum();
    };
    Rows<double, 3> dmean, dlog_std;
    Squash::forward(mean, raw_log_std, noise, cache);
    Squash::backward(raw_log_std, noise, cache, w_action, w_log_prob, dmean, dlog_std);
    CHECK(dlog_std(1, 0) == 0.0);
    CHECK(dlog_std(2, 1) == 0.0);
    std::span<double> mean_values(mean.data(), std::size_t(mean.size()));
    std::span<double> log_std_values(raw_log_std.data(), std::size_t(raw_log_std.size()));
    CHECK(gcrl::testing::max_gradient_error(mean_values, std::span<const double>(dmean.data(), mean_values.size()),
                                            objective) < 1e-7);
    CHECK(gcrl::testing::max_gradient_error(log_std_values,
                                            std::span<const double>(dlog_std.data(), log_std_values.size()),
                                            objective) < 1e-7);
    // The log-probability alone (w_a = 0) has a nonzero μ-gradient: the tanh correction's 2a.
    Rows<double, 3> zero_action = Rows<double, 3>::Zero(rows, 3);
    Squash::backward(raw_log_std, noise, cache, zero_action, w_log_prob, dmean, dlog_std);
    for (int r = 0; r < rows; ++r)
      CHECK(dmean(r, 0) == doctest::Approx(2 * cache.action(r, 0) * w_log_prob(r, 0)).epsilon(1e-12));
  }
}

TEST_CASE("sac critic loss: gradient w.r.t. the critics matches finite differences (double)") {
  Rng rng(21);
  SmallAgent agent(small_config(), rng);
  const auto batch = random_batch(6, rng);
  const Rows<double, 2> next_noise = random_rows<2>(6, rng);
  agent.accumulate_critic_gradients(batch, next_noise);
  gcrl::testing::check_arena_gradients(agent.critic_parameters(), [&] { return agent.critic_loss(batch, next_noise); });
  // The loss as written: mean squared errors of both critics against the targets.
  const double loss = agent.critic_loss(batch, next_noise);
  const auto& y = agent.targets();
  CHECK(loss == doctest::Approx(((agent.q1_values() - y).squaredNorm() + (agent.q2_values() - y).squaredNorm()) / 6));
}

TEST_CASE("sac critic targets: terminated rows do not bootstrap, the others do through min Q̄ − α log π") {
  Rng rng(22);
  SmallAgent agent(small_config(), rng);
  auto batch = random_batch(6, rng);
  const Rows<double, 2> next_noise = random_rows<2>(6, rng);
  agent.critic_loss(batch, next_noise);
  const Rows<double, 1> targets = agent.targets();
  const auto& next = agent.sample_actions(batch.next_observations, next_noise);
  const Rows<double, 2> next_actions = next.action();
  const Rows<double, 1> next_log_prob = next.log_prob();
  Rows<double, 1> min_q;
  agent.target_min_q(batch.next_observations, next_actions, min_q);
  for (int r = 0; r < 6; ++r) {
    INFO("row ", r);
    if (batch.bootstrap(r, 0) == 0.0) {
      CHECK(targets(r, 0) == batch.rewards(r, 0));
    } else {
      const double expected = batch.rewards(r, 0) + 0.9 * (min_q(r, 0) - 0.3 * next_log_prob(r, 0));
      CHECK(targets(r, 0) == doctest::Approx(expected).epsilon(1e-12));
      CHECK(targets(r, 0) != doctest::Approx(batch.rewards(r, 0)));
    }
  }
}

TEST_CASE("sac actor loss: gradient w.r.t. the actor matches finite differences, critics untouched (double)") {
  Rng rng(23);
  SmallAgent agent(small_config(), rng);
  // Wider log-stds than the initialisation gives, so the entropy term and the squashing matter.
  for (double& value : agent.actor_parameters().values()) value *= 2.5;
  const Rows<double, 3> observations = random_rows<3>(6, rng);
  const Rows<double, 2> noise = random_rows<2>(6, rng);
  agent.critic_parameters().zero_grad();
  const auto critics_before = values_of(agent.critic_parameters());
  agent.accumulate_actor_gradients(observations, noise);
  for (double g : agent.critic_parameters().grads()) REQUIRE(g == 0.0);
  gcrl::testing::check_arena_gradients(agent.actor_parameters(), [&] { return agent.actor_loss(observations, noise); });
  CHECK(values_of(agent.critic_parameters()) == critics_before);

  // The loss as written: mean(α log π(ã|s) − min(Q1, Q2)(s, ã)).
  const double loss = agent.actor_loss(observations, noise);
  double expected = 0.0;
  for (int r = 0; r < 6; ++r)
    expected += 0.3 * agent.pass().log_prob()(r, 0) - std::min(agent.q1_values()(r, 0), agent.q2_values()(r, 0));
  CHECK(loss == doctest::Approx(expected / 6).epsilon(1e-12));
}

TEST_CASE("sac alpha loss: gradient w.r.t. log α matches finite differences, and its sign") {
  Rng rng(24);
  SmallAgent agent(small_config(), rng);
  const double mean_log_prob = -0.7;  // an entropy estimate of 0.7, above the target −2: α must shrink
  agent.accumulate_alpha_gradient(mean_log_prob);
  gcrl::testing::check_arena_gradients(agent.alpha_parameters(), [&] { return agent.alpha_loss(mean_log_prob); });
  CHECK(agent.alpha_parameters().grads()[0] == doctest::Approx(-(mean_log_prob - 2.0)));
  CHECK(agent.target_entropy() == -2.0);
  const double alpha_before = agent.alpha();
  agent.alpha_step(mean_log_prob);
  const double alpha_lowered = agent.alpha();
  CHECK(alpha_lowered < alpha_before);
  agent.alpha_step(5.0);  // an entropy of −5, below the target: α grows
  agent.alpha_step(5.0);
  CHECK(agent.alpha() > alpha_lowered);
}

TEST_CASE("sac update: targets move by exactly τ toward the critics; the actor step leaves the critics as they are") {
  Rng rng(25);
  auto config = small_config();
  config.tau = 0.05;
  SmallAgent agent(config, rng);
  const auto batch = random_batch(6, rng);
  for (int i = 0; i < 3; ++i) agent.update(batch, rng);  // targets and critics now differ

  const auto targets_before = values_of(agent.target_parameters());
  const auto critics_before = values_of(agent.critic_parameters());
  const auto actor_before = values_of(agent.actor_parameters());
  const Rows<double, 3> observations = random_rows<3>(6, rng);
  const Rows<double, 2> noise = random_rows<2>(6, rng);
  agent.actor_step(observations, noise);
  CHECK(values_of(agent.critic_parameters()) == critics_before);
  CHECK(values_of(agent.target_parameters()) == targets_before);
  CHECK(values_of(agent.actor_parameters()) != actor_before);

  agent.update(batch, rng);
  const auto targets_after = values_of(agent.target_parameters());
  const auto critics_after = values_of(agent.critic_parameters());
  double worst = 0.0, moved = 0.0;
  for (std::size_t i = 0; i < targets_after.size(); ++i) {
    const double expected = targets_before[i] + 0.05 * (critics_after[i] - targets_before[i]);
    worst = std::max(worst, std::abs(targets_after[i] - expected));
    moved = std::max(moved, std::abs(targets_after[i] - targets_before[i]));
  }
  CHECK(worst < 1e-15);
  CHECK(moved > 1e-6);
}

TEST_CASE("sac replay buffer: ring overwrite, sampling from filled rows only, bootstrap masks") {
  using Buffer = gcrl::algo::ReplayBuffer<float, 2, 1>;
  auto observation = [](double v) { return gcrl::Vec<double, 2>(v, -v); };
  auto action = [](double v) { return gcrl::Vec<double, 1>(v); };

  SUBCASE("ring overwrite") {
    Buffer buffer(3);
    for (int i = 0; i < 5; ++i) buffer.add(observation(i), action(0.1 * i), double(i), observation(i + 1), false);
    CHECK(buffer.size() == 3);
    CHECK(buffer.transitions_added() == 5);
    CHECK(buffer.next_slot() == 2);
    // Slots 0, 1 hold transitions 3, 4 (overwritten), slot 2 still transition 2.
    CHECK(buffer.reward(0) == 3.0f);
    CHECK(buffer.reward(1) == 4.0f);
    CHECK(buffer.reward(2) == 2.0f);
    CHECK(buffer.observation(1)(0, 1) == -4.0f);
    CHECK(buffer.next_observation(0)(0, 0) == 4.0f);
    CHECK(buffer.action(1)(0, 0) == doctest::Approx(0.4));
  }

  SUBCASE("sampling draws only filled rows, each of them") {
    Buffer buffer(100);
    Buffer::Batch batch;
    Rng rng(5);
    CHECK_THROWS_AS(buffer.sample(4, rng, batch), gcrl::Error);
    for (int i = 0; i < 5; ++i) buffer.add(observation(i), action(0.0), double(10 + i), observation(i + 1), false);
    std::set<int> seen;
    for (int k = 0; k < 50; ++k) {
      buffer.sample(32, rng, batch);
      REQUIRE(batch.size() == 32);
      for (int r = 0; r < 32; ++r) {
        const int reward = int(batch.rewards(r, 0));
        REQUIRE(reward >= 10);
        REQUIRE(reward < 15);
        // A row travels whole: its observation and next observation belong to its reward.
        REQUIRE(batch.observations(r, 0) == float(reward - 10));
        REQUIRE(batch.next_observations(r, 0) == float(reward - 9));
        seen.insert(reward);
      }
    }
    CHECK(seen.size() == 5);
  }

  SUBCASE("bootstrap mask: 0 after a terminal state only") {
    Buffer buffer(4);
    buffer.add(observation(0), action(0.0), 0.0, observation(1), true);   // terminated
    buffer.add(observation(1), action(0.0), 1.0, observation(2), false);  // truncated or ongoing: not stored
    Buffer::Batch batch;
    Rng rng(6);
    buffer.sample(64, rng, batch);
    for (int r = 0; r < 64; ++r) CHECK(batch.bootstrap(r, 0) == (batch.rewards(r, 0) == 0.0f ? 0.0f : 1.0f));
    CHECK(buffer.terminated(0));
    CHECK_FALSE(buffer.terminated(1));
  }

  SUBCASE("checkpoint round trip of the filled rows and the cursor") {
    Buffer buffer(3);
    for (int i = 0; i < 4; ++i) buffer.add(observation(i), action(-0.5), double(i), observation(i + 1), i == 2);
    const auto path = std::filesystem::temp_directory_path() / "gcrl_test_sac_buffer.safetensors";
    gcrl::SafetensorsWriter writer;
    buffer.write(writer, "buffer.");
    writer.save(path);
    auto file = gcrl::SafetensorsFile::load(path);
    Buffer copy(3);
    copy.read(file, "buffer.");
    file.require_all_consumed();
    CHECK(copy.size() == 3);
    CHECK(copy.next_slot() == 1);
    CHECK(copy.transitions_added() == 4);
    for (int i = 0; i < 3; ++i) {
      CHECK(copy.reward(i) == buffer.reward(i));
      CHECK(copy.terminated(i) == buffer.terminated(i));
      CHECK(copy.observation(i) == buffer.observation(i));
    }
    auto again = gcrl::SafetensorsFile::load(path);
    Buffer other(5);
    CHECK_THROWS_WITH_AS(other.read(again, "buffer."), doctest::Contains("capacity"), gcrl::Error);
    std::filesystem::remove(path);
  }
}

TEST_CASE("sac config: invalid settings throw gcrl::Error naming the field") {
  // The learner's settings: refused by nn::SacAgentConfig, by the agent built from it, and by
  // algo's SacConfig, which extends it.
  auto refused_by_agent = [](auto change, const char* field) {
    gcrl::nn::SacAgentConfig agent_config;
    change(agent_config);
    CHECK_THROWS_WITH_AS(agent_config.validate(), doctest::Contains(field), gcrl::Error);
    Rng rng(0);
    CHECK_THROWS_WITH_AS((SacAgent<float, 2, 1, 8>(agent_config, rng)), doctest::Contains(field), gcrl::Error);
    sac::SacConfig config;
    change(config);
    CHECK_THROWS_WITH_AS(config.validate(), doctest::Contains(field), gcrl::Error);
  };
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.batch_size = 0; }, "batch_size");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.tau = 0.0; }, "tau");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.tau = 1.5; }, "tau");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.gamma = 1.01; }, "gamma");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.actor_learning_rate = -1e-3; }, "actor_learning_rate");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.critic_learning_rate = 0.0; }, "critic_learning_rate");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.alpha_learning_rate = std::nan(""); }, "alpha_learning_rate");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.adam_epsilon = 0.0; }, "adam_epsilon");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.initial_alpha = 0.0; }, "initial_alpha");
  refused_by_agent([](gcrl::nn::SacAgentConfig& c) { c.target_entropy = INFINITY; }, "target_entropy");

  // The loop's settings: refused by SacConfig and by train(); the agent does not read them.
  auto refused_by_loop = [](auto change, const char* field) {
    sac::SacConfig config;
    change(config);
    CHECK_THROWS_WITH_AS(config.validate(), doctest::Contains(field), gcrl::Error);
    Rng rng(0);
    SacAgent<float, 2, 1, 8> agent(config, rng);
    PointToTarget env;
    CHECK_THROWS_WITH_AS(sac::train(env, agent, config, rng), doctest::Contains(field), gcrl::Error);
  };
  refused_by_loop([](sac::SacConfig& c) { c.total_steps = 0; }, "total_steps");
  refused_by_loop([](sac::SacConfig& c) { c.buffer_capacity = 0; }, "buffer_capacity");
  refused_by_loop([](sac::SacConfig& c) { c.buffer_capacity = 100; }, "batch_size");  // 256 rows from 100
  refused_by_loop([](sac::SacConfig& c) { c.warmup_steps = -1; }, "warmup_steps");
  refused_by_loop([](sac::SacConfig& c) { c.updates_per_step = -1; }, "updates_per_step");
  refused_by_loop([](sac::SacConfig& c) { c.eval_every = 0; }, "eval_every");
  refused_by_loop([](sac::SacConfig& c) { c.eval_episodes = -1; }, "eval_episodes");
  refused_by_loop([](sac::SacConfig& c) { c.max_eval_episode_steps = 0; }, "max_eval_episode_steps");

  sac::SacConfig fine;
  CHECK_NOTHROW(fine.validate());
  CHECK_NOTHROW(static_cast<const gcrl::nn::SacAgentConfig&>(fine).validate());
}

namespace {
using TinyAgent = SacAgent<float, 2, 1, 32>;

sac::SacConfig tiny_config(std::int64_t total_steps) {
  sac::SacConfig config;
  config.total_steps = total_steps;
  config.warmup_steps = 200;
  config.buffer_capacity = 5'000;
  config.batch_size = 32;
  config.eval_every = 250;  // a multiple of the 50-step episodes: evaluations fall on episode ends
  config.eval_episodes = 2;
  return config;
}

struct Saver {
  std::filesystem::path path;
  std::int64_t at_step;
  int saved = 0;
  template <class Run>
  void on_evaluation(const sac::EvaluationEvent& event, const Run& run) {
    if (event.step == at_step) {
      run.save(path);
      ++saved;
    }
  }
};

void check_same_state(TinyAgent& a, TinyAgent& b) {
  auto same = [](const gcrl::ParameterArena<float>& x, const gcrl::ParameterArena<float>& y) {
    return std::equal(x.values().begin(), x.values().end(), y.values().begin());
  };
  CHECK(same(a.actor_parameters(), b.actor_parameters()));
  CHECK(same(a.critic_parameters(), b.critic_parameters()));
  CHECK(same(a.target_parameters(), b.target_parameters()));
  CHECK(a.log_alpha() == b.log_alpha());
  CHECK(a.critic_optimizer().first_moment() == b.critic_optimizer().first_moment());
  CHECK(a.actor_optimizer().second_moment() == b.actor_optimizer().second_moment());
  CHECK(a.alpha_optimizer().steps() == b.alpha_optimizer().steps());
}
}  // namespace

TEST_CASE("sac checkpoint: a run resumed at an episode end continues bit for bit") {
  const auto path = std::filesystem::temp_directory_path() / "gcrl_test_sac_run.safetensors";
  PointToTarget env;

  Rng rng_whole(3);
  TinyAgent whole(tiny_config(1000), rng_whole);
  const auto whole_result = sac::train(env, whole, tiny_config(1000), rng_whole);

  Rng rng_first(3);
  TinyAgent first(tiny_config(500), rng_first);
  Saver saver{path, 500};
  sac::train(env, first, tiny_config(500), rng_first, saver);
  REQUIRE(saver.saved == 1);

  Rng rng_resumed(12345);  // overwritten by the checkpoint
  TinyAgent resumed(tiny_config(1000), rng_resumed);
  PointToTarget fresh_env;
  const auto resumed_result = sac::train(fresh_env, resumed, tiny_config(1000), rng_resumed, gcrl::algo::NoObserver{}, path);
  CHECK(resumed_result.steps == 1000);
  CHECK(resumed_result.gradient_steps == whole_result.gradient_steps);
  CHECK(resumed_result.episodes == whole_result.episodes);
  CHECK(resumed_result.final_evaluation.mean_return == whole_result.final_evaluation.mean_return);
  check_same_state(whole, resumed);
  std::filesystem::remove(path);
}

TEST_CASE("sac checkpoint: another agent or buffer capacity is refused unchanged; the buffer may be left out") {
  const auto path = std::filesystem::temp_directory_path() / "gcrl_test_sac_refused.safetensors";
  Rng rng(4);
  const auto config = tiny_config(500);
  TinyAgent agent(config, rng);
  sac::Run<PointToTarget, TinyAgent> run(agent, config, rng);
  for (int i = 0; i < 10; ++i)
    run.buffer().add(PointToTarget::Observation(0.1 * i, 0), PointToTarget::Action(0), 0.0,
                     PointToTarget::Observation(0, 0), false);
  run.step = 77;
  run.save(path);

  SUBCASE("another agent's checkpoint is refused and changes nothing") {
    SacAgent<float, 2, 1, 16> other(config, rng);
    const std::vector<float> before(other.actor_parameters().values().begin(), other.actor_parameters().values().end());
    sac::Run<PointToTarget, SacAgent<float, 2, 1, 16>> other_run(other, config, rng);
    CHECK_THROWS_WITH_AS(other_run.load(path), doctest::Contains("shape"), gcrl::Error);
    CHECK(std::equal(before.begin(), before.end(), other.actor_parameters().values().begin()));
    CHECK(other_run.step == 0);
  }
  SUBCASE("another buffer capacity is refused") {
    auto other_config = config;
    other_config.buffer_capacity = 4'000;
    TinyAgent other(other_config, rng);
    sac::Run<PointToTarget, TinyAgent> other_run(other, other_config, rng);
    CHECK_THROWS_WITH_AS(other_run.load(path), doctest::Contains("capacity"), gcrl::Error);
    CHECK(other_run.step == 0);
  }
  SUBCASE("with the buffer, and without it (the agent is restored, the buffer starts empty)") {
    Rng other_rng(6);
    TinyAgent restored(config, other_rng);
    sac::Run<PointToTarget, TinyAgent> restored_run(restored, config, other_rng);
    restored_run.load(path);
    CHECK(restored_run.step == 77);
    CHECK(restored_run.buffer().size() == 10);
    CHECK(restored_run.buffer().observation(3)(0, 0) == 0.3f);
    check_same_state(agent, restored);

    auto no_buffer = config;
    no_buffer.checkpoint_replay_buffer = false;
    sac::Run<PointToTarget, TinyAgent> lean_run(agent, no_buffer, rng);
    lean_run.step = 78;
    lean_run.save(path);
    restored_run.load(path);
    CHECK(restored_run.step == 78);
    CHECK(restored_run.buffer().size() == 0);
  }
  std::filesystem::remove(path);
}

namespace {
// Three-step episodes that end terminated (even episodes) or truncated (odd ones); the
// observation is (t, episode parity).
struct AlternatingEnd {
  static constexpr int obs_dim = 2;
  static constexpr int action_dim = 1;
  static constexpr double action_low = -2.0;
  static constexpr double action_high = 4.0;
  using Observation = gcrl::Vec<double, 2>;
  using Action = gcrl::Vec<double, 1>;
  int t = 0, episode = -1;
  std::vector<double> actions_seen;
  Observation reset(Rng&) {
    t = 0;
    ++episode;
    return Observation(0.0, episode % 2);
  }
  gcrl::env::StepResult<Observation> step(const Action& action) {
    actions_seen.push_back(action[0]);
    ++t;
    const bool end = t == 3;
    return {Observation(t, episode % 2), 1.0, end && episode % 2 == 0, end && episode % 2 == 1};
  }
};

struct BufferCheck {
  int checked = 0, terminal = 0, truncated = 0;
  std::vector<sac::EpisodeEvent> episodes;
  void on_episode(const sac::EpisodeEvent& event) { episodes.push_back(event); }
  template <class Run>
  void on_evaluation(const sac::EvaluationEvent& event, const Run& run) {
    if (event.step != 30) return;
    const auto& buffer = run.buffer();
    REQUIRE(buffer.size() == 30);
    for (std::int64_t i = 0; i < buffer.size(); ++i) {
      const bool last = buffer.next_observation(i)(0, 0) == 3.0f;
      const bool even = buffer.next_observation(i)(0, 1) == 0.0f;
      CHECK(buffer.terminated(i) == (last && even));  // truncation is not stored: it bootstraps
      terminal += buffer.terminated(i);
      truncated += last && !even;
      ++checked;
    }
  }
};
}  // namespace

TEST_CASE("sac train: terminated ends the return, truncated bootstraps; actions are scaled to the box") {
  AlternatingEnd env;
  Rng rng(2);
  sac::SacConfig config;
  config.total_steps = 30;
  config.warmup_steps = 30;  // random actions throughout
  config.buffer_capacity = 100;
  config.batch_size = 8;
  config.eval_every = 30;
  config.eval_episodes = 1;
  SacAgent<float, 2, 1, 8> agent(config, rng);
  BufferCheck check;
  const auto result = sac::train(env, agent, config, rng, check);
  CHECK(check.checked == 30);
  CHECK(check.terminal == 5);
  CHECK(check.truncated == 5);
  REQUIRE(check.episodes.size() == 10);
  for (std::size_t e = 0; e < 10; ++e) {
    CHECK(check.episodes[e].length == 3);
    CHECK(check.episodes[e].episode_return == 3.0);
    CHECK(check.episodes[e].terminated == (e % 2 == 0));
  }
  CHECK(result.gradient_steps == 0);
  // The training env's actions (the evaluation ran on a copy) span the box [−2, 4], not [−1, 1].
  REQUIRE(env.actions_seen.size() == 30);
  const auto [low, high] = std::minmax_element(env.actions_seen.begin(), env.actions_seen.end());
  CHECK(*low >= -2.0);
  CHECK(*high <= 4.0);
  CHECK(*low < -1.0);
  CHECK(*high > 2.0);
}

namespace {
struct LearningCurve {
  std::vector<double> returns;
  int episodes = 0;
  template <class Run>
  void on_evaluation(const sac::EvaluationEvent& event, const Run&) {
    returns.push_back(event.result.mean_return);
  }
  void on_episode(const sac::EpisodeEvent&) { ++episodes; }
};
}  // namespace

TEST_CASE("sac learns to move a point to its target (fixed seed), far better than random actions") {
  PointToTarget env;
  Rng rng(7);
  sac::SacConfig config;
  config.total_steps = 6'000;
  config.warmup_steps = 1'000;
  config.buffer_capacity = 10'000;
  config.batch_size = 128;
  config.eval_every = 1'000;
  config.eval_episodes = 20;
  SacAgent<float, 2, 1, 64> agent(config, rng);
  LearningCurve curve;
  const auto result = sac::train(env, agent, config, rng, curve);
  Rng random_rng(8);
  PointToTarget random_env;
  const auto random = sac::evaluate_random(random_env, 100, 1000, random_rng);
  Rng final_rng(9);
  const auto learned = sac::evaluate(env, agent, 100, 1000, final_rng);
  std::string curve_text;
  for (double r : curve.returns) curve_text += std::to_string(r) + " ";
  MESSAGE("point-to-target returns: random " << random.mean_return << ", SAC " << learned.mean_return
                                             << " (evaluations: " << curve_text << "), alpha " << agent.alpha()
                                             << ", " << result.updates_per_second << " updates/s");
  CHECK(result.gradient_steps == 5'000);
  CHECK(curve.episodes == 120);
  CHECK(learned.mean_length == 50.0);
  CHECK(random.mean_return < -20.0);
  CHECK(learned.mean_return > -8.0);
  CHECK(learned.mean_return - random.mean_return > 15.0);
}

TEST_CASE("sac on HalfCheetah (fixed seed, 10k steps, 64 units) ends far above the random policy") {
  // 10k steps is early for HalfCheetah (SAC runs forward after ~50k): what it learns first is
  // to stop paying the control cost that a uniform random policy pays (0.1·|a|², about −200 of
  // the random return's −250) without losing ground, which the margin checks.
  using Cheetah = gcrl::env::HalfCheetah;
  Cheetah env;
  Rng rng(2);
  sac::SacConfig config;
  config.total_steps = 10'000;
  config.warmup_steps = 2'000;
  config.buffer_capacity = 10'000;
  config.batch_size = 128;
  config.eval_every = 10'000;
  config.eval_episodes = 1;
  SacAgent<float, Cheetah::obs_dim, Cheetah::action_dim, 64> agent(config, rng);
  const auto result = sac::train(env, agent, config, rng);
  Cheetah evaluation_env;
  Rng random_rng(101);
  const auto random = sac::evaluate_random(evaluation_env, 5, 1000, random_rng);
  Rng final_rng(100);
  const auto learned = sac::evaluate(evaluation_env, agent, 5, 1000, final_rng);
  MESSAGE("HalfCheetah returns after 10k steps: random " << random.mean_return << " ± " << random.std_return << ", SAC "
                                                         << learned.mean_return << " ± " << learned.std_return << ", "
                                                         << result.updates_per_second << " updates/s");
  CHECK(result.gradient_steps == 8'000);
  CHECK(random.mean_return < -150.0);
  CHECK(learned.mean_return > -100.0);
  CHECK(learned.mean_return - random.mean_return > 150.0);
}
