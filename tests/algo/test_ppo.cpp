// PPO: GAE against a hand-computed example, the clipped loss and its derivatives (finite
// differences in double), the actor-critics' backward (finite differences in double), and
// short fixed-seed runs that must learn: a two-armed bandit, a corridor, a continuous bandit.
#include <doctest/doctest.h>

#include <cmath>
#include <vector>

#include "gcrl/algo/gae.hpp"
#include "gcrl/algo/ppo.hpp"
#include "gcrl/algo/ppo_loss.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/nn/actor_critic.hpp"

namespace {

using gcrl::Rng;
namespace ppo = gcrl::algo::ppo;

// One step per episode; arm 1 pays 1 and counts as success, arm 0 pays 0.
struct TwoArmedBandit {
  static constexpr int obs_dim = 1;
  static constexpr int num_actions = 2;
  using Observation = gcrl::Vec<double, 1>;
  using Action = int;
  bool won = false;
  Observation reset(Rng&) { return Observation(1.0); }
  gcrl::env::StepResult<Observation> step(const Action& action) {
    won = action == 1;
    return {Observation(1.0), won ? 1.0 : 0.0, true, false};
  }
  bool last_step_succeeded() const { return won; }
};

// Cells 0 .. Length-1; start at 0, +1 and termination at the far end; left/right moves,
// clamped; truncated after 2·Length steps. A random walk rarely gets there in time.
template <int Length>
struct Corridor {
  static constexpr int obs_dim = 1;
  static constexpr int num_actions = 2;
  using Observation = gcrl::Vec<double, 1>;
  using Action = int;
  int position = 0;
  int elapsed = 0;
  Observation reset(Rng&) {
    position = 0;
    elapsed = 0;
    return Observation(0.0);
  }
  gcrl::env::StepResult<Observation> step(const Action& action) {
    position = std::clamp(position + (action == 1 ? 1 : -1), 0, Length - 1);
    ++elapsed;
    const bool at_goal = position == Length - 1;
    return {Observation(double(position)), at_goal ? 1.0 : 0.0, at_goal, !at_goal && elapsed >= 2 * Length};
  }
};

// One continuous action in [-1, 1]; success within 0.1 of 0.5, reward 1 − 4(a − 0.5)².
struct ContinuousBandit {
  static constexpr int obs_dim = 1;
  static constexpr int action_dim = 1;
  static constexpr double action_low = -1.0;
  static constexpr double action_high = 1.0;
  using Observation = gcrl::Vec<double, 1>;
  using Action = gcrl::Vec<double, 1>;
  bool hit = false;
  Observation reset(Rng&) { return Observation(1.0); }
  gcrl::env::StepResult<Observation> step(const Action& action) {
    const double a = std::clamp(action[0], action_low, action_high);
    hit = std::abs(a - 0.5) < 0.1;
    return {Observation(1.0), 1.0 - 4.0 * (a - 0.5) * (a - 0.5), true, false};
  }
  bool last_step_succeeded() const { return hit; }
};

static_assert(gcrl::env::Environment<TwoArmedBandit>);
static_assert(gcrl::env::Environment<Corridor<6>>);
static_assert(gcrl::env::Environment<ContinuousBandit>);
static_assert(gcrl::algo::PpoPolicyFor<gcrl::nn::CategoricalActorCritic<float, 1, 2>, TwoArmedBandit>);
static_assert(gcrl::algo::PpoPolicyFor<gcrl::nn::GaussianActorCritic<float, 1, 1>, ContinuousBandit>);

struct Recorder {
  std::vector<ppo::UpdateEvent> updates;
  void on_update(const ppo::UpdateEvent& event) { updates.push_back(event); }
};

double mean_success(const std::vector<ppo::UpdateEvent>& updates, std::size_t first, std::size_t last) {
  double sum = 0.0;
  for (std::size_t i = first; i < last; ++i) sum += updates[i].success_ratio;
  return sum / double(last - first);
}

}  // namespace

TEST_CASE("GAE: a hand-computed example, and environments are independent") {
  // γ = λ = 0.5, one environment, the episode ends after step 1.
  const std::vector<double> rewards{1.0, 0.0, 2.0}, values{0.5, 1.0, 1.5}, ended{0.0, 1.0, 0.0};
  const std::vector<double> next_values{2.0};
  std::vector<double> advantages(3), returns(3);
  gcrl::algo::compute_gae(rewards, values, ended, next_values, 0.5, 0.5, advantages, returns);
  // t=2: δ = 2 + 0.5·2 − 1.5 = 1.5.  t=1 (ended): δ = −1, A = −1.  t=0: δ = 1 + 0.5·1 − 0.5 = 1,
  // A = 1 + 0.25·(−1) = 0.75.
  CHECK(advantages[2] == doctest::Approx(1.5));
  CHECK(advantages[1] == doctest::Approx(-1.0));
  CHECK(advantages[0] == doctest::Approx(0.75));
  CHECK(returns[0] == doctest::Approx(1.25));
  CHECK(returns[1] == doctest::Approx(0.0));
  CHECK(returns[2] == doctest::Approx(3.0));

  // Two environments interleaved (t·E + e): the first is the example above, the second its own.
  const std::vector<double> rewards2{1.0, 0.3, 0.0, -0.2, 2.0, 0.7}, values2{0.5, 0.1, 1.0, 0.4, 1.5, -0.3};
  const std::vector<double> ended2{0.0, 1.0, 1.0, 0.0, 0.0, 0.0}, next2{2.0, 0.9};
  std::vector<double> adv2(6), ret2(6);
  gcrl::algo::compute_gae(rewards2, values2, ended2, next2, 0.5, 0.5, adv2, ret2);
  for (int t = 0; t < 3; ++t) CHECK(adv2[std::size_t(2 * t)] == doctest::Approx(advantages[std::size_t(t)]));
  // Second: t=2: δ = 0.7 + 0.5·0.9 + 0.3 = 1.45; t=1: δ = −0.2 + 0.5·(−0.3) − 0.4 = −0.75,
  // A = −0.75 + 0.25·1.45 = −0.3875; t=0 (ended): δ = 0.3 − 0.1 = 0.2, A = 0.2.
  CHECK(adv2[5] == doctest::Approx(1.45));
  CHECK(adv2[3] == doctest::Approx(-0.3875));
  CHECK(adv2[1] == doctest::Approx(0.2));
}

TEST_CASE("PPO loss: values of the clipped branches and derivatives by finite differences") {
  ppo::LossCoefficients c;  // 0.2, clipped value loss, 0.01, 0.5
  // Hand cases: A > 0 and ρ > 1 + ε: clipped, no policy gradient. A < 0 and ρ > 1 + ε:
  // the unclipped term is larger, the gradient flows.
  {
    const std::vector<double> log_prob{std::log(1.5), std::log(1.5)}, old_log_prob{0.0, 0.0};
    const std::vector<double> entropy{1.0, 1.0}, value{0.0, 0.0}, old_value{0.0, 0.0};
    const std::vector<double> advantages{1.0, -1.0}, returns{0.0, 0.0};
    std::vector<double> dlp(2), dh(2), dv(2);
    const auto parts = ppo::clipped_loss(log_prob, entropy, value, old_log_prob, old_value, advantages, returns, c,
                                         dlp, dh, dv);
    CHECK(parts.policy == doctest::Approx((-1.2 + 1.5) / 2));
    CHECK(dlp[0] == 0.0);
    CHECK(dlp[1] == doctest::Approx(1.5 / 2));
    CHECK(parts.clip_fraction == doctest::Approx(1.0));
    CHECK(parts.entropy == doctest::Approx(1.0));
    CHECK(dh[0] == doctest::Approx(-0.01 / 2));
    CHECK(parts.total == doctest::Approx(parts.policy - 0.01 * 1.0));
  }

  Rng rng(17);
  constexpr int batch = 24;
  std::vector<double> log_prob(batch), entropy(batch), value(batch), old_log_prob(batch), old_value(batch),
      advantages(batch), returns(batch);
  for (int i = 0; i < batch; ++i) {
    old_log_prob[i] = rng.uniform(-2.0, -0.1);
    log_prob[i] = old_log_prob[i] + rng.uniform(-0.5, 0.5);  // ratios both inside and outside the clip
    entropy[i] = rng.uniform(0.1, 1.3);
    old_value[i] = rng.normal();
    value[i] = old_value[i] + rng.uniform(-0.5, 0.5);
    advantages[i] = rng.normal();
    returns[i] = old_value[i] + rng.normal();
  }
  for (bool clip_value : {true, false}) {
    c.clip_value_loss = clip_value;
    std::vector<double> dlp(batch), dh(batch), dv(batch), scratch(batch);
    ppo::clipped_loss(log_prob, entropy, value, old_log_prob, old_value, advantages, returns, c, dlp, dh, dv);
    auto loss_at = [&](std::vector<double>& input, int i, double delta) {
      const double saved = input[std::size_t(i)];
      input[std::size_t(i)] = saved + delta;
      const double total = ppo::clipped_loss(log_prob, entropy, value, old_log_prob, old_value, advantages, returns,
                                             c, scratch, scratch, scratch)
                               .total;
      input[std::size_t(i)] = saved;
      return total;
    };
    constexpr double h = 1e-6;
    int clipped_samples = 0;
    for (int i = 0; i < batch; ++i) {
      CHECK(dlp[std::size_t(i)] == doctest::Approx((loss_at(log_prob, i, h) - loss_at(log_prob, i, -h)) / (2 * h)).epsilon(1e-6));
      CHECK(dh[std::size_t(i)] == doctest::Approx((loss_at(entropy, i, h) - loss_at(entropy, i, -h)) / (2 * h)).epsilon(1e-6));
      CHECK(dv[std::size_t(i)] == doctest::Approx((loss_at(value, i, h) - loss_at(value, i, -h)) / (2 * h)).epsilon(1e-6));
      if (dlp[std::size_t(i)] == 0.0) ++clipped_samples;
    }
    CHECK(clipped_samples > 0);  // the clipped branch was exercised
    CHECK(clipped_samples < batch);
  }
}

TEST_CASE("PPO: advantage normalisation gives mean 0 and (unbiased) standard deviation 1") {
  std::vector<double> advantages{1.0, 2.0, 3.0, 6.0};
  ppo::normalize_advantages(advantages);
  double mean = 0, square = 0;
  for (double a : advantages) mean += a / 4;
  for (double a : advantages) square += (a - mean) * (a - mean) / 3;
  CHECK(mean == doctest::Approx(0.0).epsilon(1e-12));
  CHECK(square == doctest::Approx(1.0).epsilon(1e-6));
}

namespace {
// J = Σ_i w_lp·log π + w_h·H + w_v·V; backward(w) must give dJ/dθ.
template <class Policy, class Actions>
void check_actor_critic_gradient(Policy& policy, const gcrl::Rows<double, Policy::obs_dim>& observations,
                                 const Actions& actions) {
  const auto batch = static_cast<std::size_t>(observations.rows());
  Rng rng(99);
  std::vector<double> w_lp(batch), w_h(batch), w_v(batch);
  for (std::size_t i = 0; i < batch; ++i) {
    w_lp[i] = rng.normal();
    w_h[i] = rng.normal();
    w_v[i] = rng.normal();
  }
  std::vector<double> lp, h, v;
  auto objective = [&] {
    policy.evaluate(observations, actions, lp, h, v);
    double total = 0.0;
    for (std::size_t i = 0; i < batch; ++i) total += w_lp[i] * lp[i] + w_h[i] * h[i] + w_v[i] * v[i];
    return total;
  };
  objective();
  policy.parameters().zero_grad();
  policy.backward(w_lp, w_h, w_v);
  auto values = policy.parameters().values();
  auto grads = policy.parameters().grads();
  double worst = 0.0;
  for (const auto& tensor : policy.parameters().tensors()) {
    for (std::size_t k = 0; k < tensor.size; ++k) {
      double& p = values[tensor.offset + k];
      const double saved = p;
      p = saved + 1e-6;
      const double up = objective();
      p = saved - 1e-6;
      const double down = objective();
      p = saved;
      const double numeric = (up - down) / 2e-6;
      const double analytic = grads[tensor.offset + k];
      worst = std::max(worst, std::abs(numeric - analytic) / std::max(1.0, std::abs(numeric) + std::abs(analytic)));
    }
  }
  CHECK(worst < 1e-6);
}
}  // namespace

TEST_CASE("Actor-critics: backward matches finite differences (double)") {
  Rng rng(4);
  gcrl::Rows<double, 3> observations(5, 3);
  for (int r = 0; r < 5; ++r)
    for (int c = 0; c < 3; ++c) observations(r, c) = rng.normal();
  SUBCASE("categorical") {
    gcrl::nn::CategoricalActorCritic<double, 3, 4, 8> policy(rng);
    // Larger output weights than the 0.01 init, so the softmax is not near uniform.
    policy.actor().layer<2>().weight *= 100.0;
    const std::vector<int> actions{0, 3, 1, 2, 3};
    check_actor_critic_gradient(policy, observations, actions);
  }
  SUBCASE("diagonal Gaussian") {
    gcrl::nn::GaussianActorCritic<double, 3, 2, 8> policy(rng);
    auto arena_values = policy.parameters().values();
    const auto* log_std = policy.parameters().find("actor_logstd");
    REQUIRE(log_std != nullptr);
    arena_values[log_std->offset] = -0.3;
    arena_values[log_std->offset + 1] = 0.4;
    std::vector<gcrl::Vec<double, 2>> actions;
    for (int i = 0; i < 5; ++i) actions.emplace_back(rng.normal(), rng.normal());
    check_actor_critic_gradient(policy, observations, actions);
  }
}

TEST_CASE("Orthogonal initialisation: orthonormal rows or columns times the gain") {
  Rng rng(8);
  gcrl::nn::CategoricalActorCritic<double, 4, 4, 64> policy(rng);
  const auto& first = policy.actor().layer<0>();  // 64 × 4: orthonormal columns, gain √2
  const Eigen::MatrixXd gram = first.weight.transpose() * first.weight;
  CHECK((gram - 2.0 * Eigen::MatrixXd::Identity(4, 4)).cwiseAbs().maxCoeff() < 1e-9);
  const auto& last = policy.actor().layer<2>();   // 4 × 64: orthonormal rows, gain 0.01
  const Eigen::MatrixXd rows = last.weight * last.weight.transpose();
  CHECK((rows - 1e-4 * Eigen::MatrixXd::Identity(4, 4)).cwiseAbs().maxCoeff() < 1e-12);
  CHECK(first.bias.cwiseAbs().maxCoeff() == 0.0);
}

TEST_CASE("PPO learns a two-armed bandit") {
  Rng rng(1);
  gcrl::nn::CategoricalActorCritic<float, 1, 2> policy(rng);
  ppo::Config config;
  config.num_envs = 4;
  config.num_steps = 32;
  config.total_steps = 40 * 128;
  config.learning_rate = 2.5e-3;
  Recorder recorder;
  const auto result = ppo::train(TwoArmedBandit{}, policy, config, rng, recorder);
  REQUIRE(recorder.updates.size() == 40);
  CHECK(result.steps == 40 * 128);
  const double early = recorder.updates[0].success_ratio;
  const double late = mean_success(recorder.updates, 35, 40);
  MESSAGE("bandit success: first update " << early << ", last updates " << late);
  CHECK(early < 0.65);
  CHECK(late > 0.95);
}

TEST_CASE("PPO learns a corridor with a sparse reward") {
  Rng rng(2);
  gcrl::nn::CategoricalActorCritic<float, 1, 2> policy(rng);
  ppo::Config config;  // the reference's defaults, but a shorter run and a larger step size
  config.total_steps = 40 * 512;
  config.learning_rate = 1e-3;
  Recorder recorder;
  ppo::train(Corridor<7>{}, policy, config, rng, recorder);
  REQUIRE(recorder.updates.size() == 40);
  const double early = mean_success(recorder.updates, 0, 3);
  const double late = mean_success(recorder.updates, 35, 40);
  MESSAGE("corridor success: first updates " << early << ", last updates " << late);
  CHECK(early < 0.5);
  CHECK(late > 0.9);
}

TEST_CASE("PPO with a diagonal Gaussian learns a continuous bandit") {
  Rng rng(3);
  gcrl::nn::GaussianActorCritic<float, 1, 1> policy(rng);
  ppo::Config config;
  config.num_envs = 4;
  config.num_steps = 64;
  config.total_steps = 120 * 256;
  config.learning_rate = 3e-3;
  config.entropy_coef = 0.0;
  Recorder recorder;
  ppo::train(ContinuousBandit{}, policy, config, rng, recorder);
  const double early = mean_success(recorder.updates, 0, 3);
  const double late = mean_success(recorder.updates, 115, 120);
  const double mean = policy.mean(ContinuousBandit::Observation(1.0))[0];
  MESSAGE("continuous bandit success: first updates " << early << ", last updates " << late << ", mean " << mean
                                                      << ", log std " << policy.log_std(0));
  CHECK(early < 0.15);
  CHECK(late > 0.5);
  CHECK(std::abs(mean - 0.5) < 0.05);
}

TEST_CASE("PPO: an invalid config is refused with a clear error") {
  ppo::Config config;
  config.num_minibatches = 3;  // 512 is not divisible by 3
  CHECK_THROWS_WITH_AS(config.validate(), doctest::Contains("num_minibatches"), gcrl::Error);
  config = ppo::Config{};
  config.total_steps = 100;
  CHECK_THROWS_AS(config.validate(), gcrl::Error);
}
