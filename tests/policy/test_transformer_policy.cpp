// The transformer GCSL policies: every variant's whole forward pass is gradient-checked in
// double, the hindsight mask hides exactly what it should, acting from an episode's history
// gives the training forward's logits, and the TGT wrapper follows its EMA.
#include <algorithm>
#include <cmath>
#include <utility>
#include <vector>

#include <doctest/doctest.h>

#include "../gradient_check.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/nn/target_network_policy.hpp"
#include "gcrl/nn/transformer_policy.hpp"
#include "tiny_policy.hpp"

namespace {

using namespace gcrl;
using namespace gcrl::nn;

using testing::TinyConfig;
using testing::TinyEnv;
using testing::TinyFullGoalLast;

constexpr int horizon = 6;

template <class Policy>
typename Policy::Batch random_batch(int size, Rng& rng) {
  typename Policy::Batch batch;
  batch.resize(size, horizon, Policy::needs_trajectories);
  for (int b = 0; b < size; ++b) {
    const int k = static_cast<int>(rng.below(horizon - 1));
    const int g = k + 1 + static_cast<int>(rng.below(std::uint64_t(horizon - 1 - k)));
    if (Policy::needs_trajectories) {
      for (int t = 0; t < horizon; ++t) {
        for (int i = 0; i < TinyEnv::obs_dim; ++i) batch.trajectories(b * horizon + t, i) = rng.normal();
        batch.trajectory_actions[std::size_t(b * horizon + t)] = static_cast<int>(rng.below(TinyEnv::num_actions));
      }
      batch.current_index[std::size_t(b)] = k;
      batch.goal_index[std::size_t(b)] = g;
      batch.observations.row(b) = batch.trajectories.row(b * horizon + k);
      batch.actions[std::size_t(b)] = batch.trajectory_actions[std::size_t(b * horizon + k)];
    } else {
      for (int i = 0; i < TinyEnv::obs_dim; ++i) batch.observations(b, i) = rng.normal();
      batch.actions[std::size_t(b)] = static_cast<int>(rng.below(TinyEnv::num_actions));
    }
    for (int i = 0; i < TinyEnv::goal_dim; ++i) batch.goals(b, i) = rng.normal();
  }
  return batch;
}

// The loss without touching the arena's gradients (what the finite differences evaluate).
template <class Policy>
double loss_only(Policy& policy, const typename Policy::Batch& batch) {
  auto grads = policy.parameters().grads();
  std::vector<double> saved(grads.begin(), grads.end());
  const double loss = policy.accumulate_gradients(batch);
  std::copy(saved.begin(), saved.end(), grads.begin());
  return loss;
}

template <class Config>
void check_variant_gradients() {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  Rng rng(7);
  Policy policy(rng);
  const auto batch = random_batch<Policy>(5, rng);
  policy.parameters().zero_grad();
  const double loss = policy.accumulate_gradients(batch);
  CHECK(std::isfinite(loss));
  CHECK(loss > 0.0);
  testing::check_arena_gradients(policy.parameters(), [&] { return loss_only(policy, batch); }, 1e-5, 25, 1e-3);
}

}  // namespace

TEST_CASE("transformer policy: whole-forward gradients of every variant (double)") {
  SUBCASE("sequence, base") { check_variant_gradients<TinyConfig<Decoding::Sequence, GoalMixing::Base, false>>(); }
  SUBCASE("sequence, concat") { check_variant_gradients<TinyConfig<Decoding::Sequence, GoalMixing::Concat, false>>(); }
  SUBCASE("sequence, film") { check_variant_gradients<TinyConfig<Decoding::Sequence, GoalMixing::Film, false>>(); }
  SUBCASE("sequence, gated") { check_variant_gradients<TinyConfig<Decoding::Sequence, GoalMixing::Gated, false>>(); }
  SUBCASE("sequence, gated + VICReg") {
    check_variant_gradients<TinyConfig<Decoding::Sequence, GoalMixing::Gated, true>>();
  }
  SUBCASE("sequence, learned positions") {
    check_variant_gradients<TinyConfig<Decoding::Sequence, GoalMixing::Gated, false, Positional::Learned>>();
  }
  SUBCASE("constrained") { check_variant_gradients<TinyConfig<Decoding::Constrained, GoalMixing::Base, false>>(); }
  SUBCASE("constrained + VICReg") {
    check_variant_gradients<TinyConfig<Decoding::Constrained, GoalMixing::Gated, true>>();
  }
  SUBCASE("full decoding") { check_variant_gradients<TinyConfig<Decoding::Full, GoalMixing::Base, false>>(); }
  SUBCASE("full decoding + VICReg + sinusoidal positions") {
    check_variant_gradients<TinyConfig<Decoding::Full, GoalMixing::Base, true, Positional::Sinusoidal>>();
  }
  SUBCASE("full decoding, goal last") { check_variant_gradients<TinyFullGoalLast<false>>(); }
  SUBCASE("full decoding, goal last + VICReg") { check_variant_gradients<TinyFullGoalLast<true>>(); }
}

namespace {
// Grouping the batch by length changes how rows are batched, not the function.
template <class Config>
void check_grouping_is_exact() {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  Rng rng(9);
  Policy policy(rng);
  const auto batch = random_batch<Policy>(7, rng);
  std::vector<double> losses, reference;
  for (int group_size : {7, 1, 3}) {
    policy.set_group_size(group_size);
    policy.parameters().zero_grad();
    losses.push_back(policy.accumulate_gradients(batch));
    auto grads = policy.parameters().grads();
    if (reference.empty()) {
      reference.assign(grads.begin(), grads.end());
      continue;
    }
    double worst = 0.0;
    for (std::size_t i = 0; i < grads.size(); ++i) worst = std::max(worst, std::abs(grads[i] - reference[i]));
    INFO("group size ", group_size);
    CHECK(worst < 1e-12);
    CHECK(losses.back() == doctest::Approx(losses.front()).epsilon(1e-12));
  }
}
}  // namespace

TEST_CASE("transformer policy: training in length groups is exact") {
  check_grouping_is_exact<TinyConfig<Decoding::Sequence, GoalMixing::Gated, true>>();
  check_grouping_is_exact<TinyConfig<Decoding::Full, GoalMixing::Base, true>>();
  check_grouping_is_exact<TinyFullGoalLast<false>>();
  check_grouping_is_exact<TinyConfig<Decoding::Constrained, GoalMixing::Film, false>>();
}

namespace {
// Two threads: the length groups alternate between the policy and its replica over the same
// weights, whose gradients are summed in. Without dropout that is one thread's result.
template <class Config>
void check_two_threads_are_exact() {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  Rng rng(10);
  Policy policy(rng);
  policy.set_group_size(2);
  const auto batch = random_batch<Policy>(7, rng);  // 4 groups: 2 on each thread
  std::vector<double> grads[2];
  double losses[2];
  for (int threads : {1, 2, 2}) {  // twice on two threads: the replica is reused
    nn::set_num_threads(threads);
    policy.parameters().zero_grad();
    losses[threads - 1] = policy.accumulate_gradients(batch);
    grads[threads - 1].assign(policy.parameters().grads().begin(), policy.parameters().grads().end());
  }
  nn::set_num_threads(1);
  double worst = 0.0, scale = 0.0;
  for (std::size_t i = 0; i < grads[0].size(); ++i) {
    worst = std::max(worst, std::abs(grads[0][i] - grads[1][i]));
    scale = std::max(scale, std::abs(grads[0][i]));
  }
  CHECK(scale > 0.0);
  CHECK(worst < 1e-12 * scale);
  CHECK(losses[1] == doctest::Approx(losses[0]).epsilon(1e-12));
}
}  // namespace

TEST_CASE("transformer policy: two threads (groups split with a replica) give one thread's gradients") {
  check_two_threads_are_exact<TinyConfig<Decoding::Sequence, GoalMixing::Gated, true>>();
  check_two_threads_are_exact<TinyConfig<Decoding::Full, GoalMixing::Base, true>>();
  check_two_threads_are_exact<TinyConfig<Decoding::Constrained, GoalMixing::Film, false>>();
}

namespace {
// The loss as a function of one trajectory state: which states the hindsight mask lets in.
template <class Config>
std::vector<bool> states_that_matter(int k, int g) {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  Rng rng(3);
  Policy policy(rng);
  auto batch = random_batch<Policy>(1, rng);
  batch.current_index[0] = k;
  batch.goal_index[0] = g;
  batch.observations.row(0) = batch.trajectories.row(k);
  batch.actions[0] = batch.trajectory_actions[std::size_t(k)];
  const double reference = loss_only(policy, batch);
  std::vector<bool> matters(horizon);
  for (int t = 0; t < horizon; ++t) {
    auto changed = batch;
    changed.trajectories.row(t).array() += 0.5;
    if (t == k) changed.observations.row(0) = changed.trajectories.row(k);
    matters[std::size_t(t)] = std::abs(loss_only(policy, changed) - reference) > 1e-12;
  }
  return matters;
}
}  // namespace

TEST_CASE("transformer policy: the hindsight mask shows s_0..s_k and hides every later state") {
  for (int k = 0; k < horizon - 1; ++k) {
    const auto sequence = states_that_matter<TinyConfig<Decoding::Sequence, GoalMixing::Gated, false>>(k, horizon - 1);
    const auto full = states_that_matter<TinyConfig<Decoding::Full, GoalMixing::Base, false>>(k, horizon - 1);
    const auto goal_last = states_that_matter<TinyFullGoalLast<false>>(k, horizon - 1);
    for (int t = 0; t < horizon; ++t) {
      INFO("k = ", k, ", t = ", t);
      CHECK(sequence[std::size_t(t)] == (t <= k));
      CHECK(full[std::size_t(t)] == (t <= k));
      CHECK(goal_last[std::size_t(t)] == (t <= k));
    }
  }
}

TEST_CASE("transformer policy: full decoding is trained on every action from s_k to the goal state") {
  using Policy = TransformerPolicy<double, TinyEnv, TinyConfig<Decoding::Full, GoalMixing::Base, false>>;
  Rng rng(5);
  Policy policy(rng);
  auto batch = random_batch<Policy>(1, rng);
  batch.current_index[0] = 1;
  batch.goal_index[0] = 4;
  const double reference = loss_only(policy, batch);
  for (int t = 0; t < horizon; ++t) {
    auto changed = batch;
    auto& action = changed.trajectory_actions[std::size_t(t)];
    action = (action + 1) % TinyEnv::num_actions;
    INFO("t = ", t);
    CHECK((std::abs(loss_only(policy, changed) - reference) > 1e-12) == (t >= 1 && t < 4));
  }
}

namespace {
// How much the loss moves when the goal does, and the largest MLP_g gradient.
template <class Config>
std::pair<double, double> goal_influence() {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  Rng rng(6);
  Policy policy(rng);
  const auto batch = random_batch<Policy>(4, rng);
  auto moved = batch;
  moved.goals.array() += 0.7;
  const double change = std::abs(loss_only(policy, moved) - loss_only(policy, batch));
  policy.parameters().zero_grad();
  policy.accumulate_gradients(batch);
  double goal_mlp_grad = 0.0;
  const auto& arena = policy.parameters();
  for (const auto& tensor : arena.tensors())
    if (tensor.name.starts_with("goal_mlp."))
      for (double g : arena.grad_of(tensor)) goal_mlp_grad = std::max(goal_mlp_grad, std::abs(g));
  return {change, goal_mlp_grad};
}
}  // namespace

// The reference code's full decoding puts the goal token after the action queries, where the
// causal mask hides it: a goal-blind policy, one explanation of the report's plateau at 0.1–0.2.
TEST_CASE("transformer policy: full decoding sees the goal first and cannot see it last") {
  const auto [first_change, first_grad] = goal_influence<TinyConfig<Decoding::Full, GoalMixing::Base, false>>();
  CHECK(first_change > 1e-6);
  CHECK(first_grad > 1e-6);
  const auto [last_change, last_grad] = goal_influence<TinyFullGoalLast<false>>();
  CHECK(last_change == 0.0);
  CHECK(last_grad == 0.0);
}

namespace {
// Acting after s_0..s_k gives the logits the training forward computes for t_s = k.
template <class Config>
void check_acting_matches_training() {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  Rng rng(11);
  Policy policy(rng);
  auto batch = random_batch<Policy>(1, rng);
  for (int k = 0; k < horizon - 1; ++k) {
    batch.current_index[0] = k;
    batch.goal_index[0] = k + 1;
    batch.observations.row(0) = batch.trajectories.row(k);
    loss_only(policy, batch);
    const auto trained = policy.decoded_tokens();
    // The training logits, from the decoded token of its first decoded action.
    RowVec<double, TinyEnv::num_actions> expected =
        trained.row(0) * policy.action_head.weight.transpose() + policy.action_head.bias;
    policy.reset_episode();
    RowVec<double, TinyEnv::num_actions> acted;
    for (int t = 0; t <= k; ++t) acted = policy.logits(batch.trajectories.row(t), batch.goals.row(0));
    INFO("k = ", k);
    CHECK((acted - expected).cwiseAbs().maxCoeff() < 1e-10);
  }
}
}  // namespace

TEST_CASE("transformer policy: acting from the episode's history equals the training forward") {
  check_acting_matches_training<TinyConfig<Decoding::Sequence, GoalMixing::Gated, false>>();
  check_acting_matches_training<TinyConfig<Decoding::Sequence, GoalMixing::Film, false, Positional::Learned>>();
  check_acting_matches_training<TinyConfig<Decoding::Full, GoalMixing::Base, false>>();
  check_acting_matches_training<TinyFullGoalLast<false>>();
}

namespace {
// batch_predictions() counts the argmax of every decoded row's training logits: one row per
// sample, or with full decoding one per action from s_k to the goal state.
template <class Config>
void check_batch_predictions() {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  Rng rng(13);
  Policy policy(rng);
  const auto batch = random_batch<Policy>(24, rng);
  // The head's bias set to cancel the decoded tokens' mean spreads the argmax over the actions
  // (at initialisation the rows' common part picks one); the forward has no dropout.
  loss_only(policy, batch);
  policy.action_head.bias = -policy.decoded_tokens().colwise().mean() * policy.action_head.weight.transpose();
  loss_only(policy, batch);
  const auto& decoded = policy.decoded_tokens();
  const Rows<double, TinyEnv::num_actions> logits =
      (decoded * policy.action_head.weight.transpose()).rowwise() + policy.action_head.bias;
  PredictedActions<TinyEnv::num_actions> expected;
  expected.add(logits);
  std::int64_t rows = 0;
  for (int b = 0; b < batch.size(); ++b)
    rows += Policy::full ? batch.goal_index[std::size_t(b)] - batch.current_index[std::size_t(b)] : 1;
  const auto& predicted = policy.batch_predictions();
  CHECK(predicted.rows() == rows);
  for (int a = 0; a < TinyEnv::num_actions; ++a) CHECK(predicted.count(a) == expected.count(a));
  CHECK(predicted.distinct() >= 2);  // not a vacuous comparison
}
}  // namespace

TEST_CASE("transformer policy: the batch's predicted actions are the argmax of its training logits") {
  check_batch_predictions<TinyConfig<Decoding::Sequence, GoalMixing::Gated, false>>();
  check_batch_predictions<TinyConfig<Decoding::Constrained, GoalMixing::Base, true>>();
  check_batch_predictions<TinyConfig<Decoding::Full, GoalMixing::Base, false>>();
}

TEST_CASE("transformer policy: the history keeps the last MaxHistory observations") {
  using Policy = TransformerPolicy<double, TinyEnv, TinyConfig<Decoding::Sequence, GoalMixing::Base, false>>;
  Rng rng(2);
  Policy policy(rng);
  const RowVec<double, 2> goal(0.3, -0.2);
  std::vector<RowVec<double, 3>> observations;
  for (int t = 0; t < 12; ++t) observations.push_back(RowVec<double, 3>::Random());
  // After 12 steps with a history of 8, the logits are those of the last 8 observations alone.
  RowVec<double, 4> long_run, short_run;
  for (const auto& observation : observations) long_run = policy.logits(observation, goal);
  policy.reset_episode();
  for (int t = 4; t < 12; ++t) short_run = policy.logits(observations[std::size_t(t)], goal);
  CHECK((long_run - short_run).cwiseAbs().maxCoeff() < 1e-12);
}

namespace {
// logits_with_goal after s_0..s_k is the last step of the same episode toward the other goal,
// and the history it leaves is the one acting alone leaves.
template <class Config>
void check_logits_with_goal() {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  Rng rng(4);
  Policy policy(rng);
  const RowVec<double, 2> goal(0.3, -0.2), other_goal(-0.7, 0.5);
  std::vector<RowVec<double, 3>> observations;
  for (int t = 0; t < 5; ++t) observations.push_back(RowVec<double, 3>::Random());
  CHECK_THROWS_AS(policy.logits_with_goal(other_goal), Error);  // no observation yet

  RowVec<double, 4> swapped, next_with_check;
  for (int t = 0; t < 4; ++t) policy.logits(observations[std::size_t(t)], goal);
  swapped = policy.logits_with_goal(other_goal);
  next_with_check = policy.logits(observations[4], goal);

  policy.reset_episode();
  RowVec<double, 4> expected_swap, expected_next;
  for (int t = 0; t < 3; ++t) policy.logits(observations[std::size_t(t)], goal);
  expected_swap = policy.logits(observations[3], other_goal);
  policy.reset_episode();
  for (int t = 0; t < 5; ++t) expected_next = policy.logits(observations[std::size_t(t)], goal);

  CHECK((swapped - expected_swap).cwiseAbs().maxCoeff() < 1e-12);
  CHECK((next_with_check - expected_next).cwiseAbs().maxCoeff() < 1e-12);
}
}  // namespace

TEST_CASE("transformer policy: logits toward another goal keep the episode's history") {
  check_logits_with_goal<TinyConfig<Decoding::Sequence, GoalMixing::Gated, false>>();
  check_logits_with_goal<TinyConfig<Decoding::Constrained, GoalMixing::Base, false>>();
  check_logits_with_goal<TinyConfig<Decoding::Full, GoalMixing::Base, false>>();
  check_logits_with_goal<TinyFullGoalLast<false>>();
}

TEST_CASE("transformer policy: a horizon longer than the history is refused") {
  using Policy = TransformerPolicy<double, TinyEnv, TinyConfig<Decoding::Sequence, GoalMixing::Base, false>>;
  Rng rng(1);
  Policy policy(rng);
  typename Policy::Batch batch;
  batch.resize(2, 9, true);
  CHECK_THROWS_WITH_AS(policy.accumulate_gradients(batch), doctest::Contains("at most 8"), gcrl::Error);
}

TEST_CASE("transformer policy: a sample whose indices do not fit its trajectory is refused") {
  using Policy = TransformerPolicy<double, TinyEnv, TinyConfig<Decoding::Sequence, GoalMixing::Base, false>>;
  Rng rng(1);
  Policy policy(rng);
  auto batch = random_batch<Policy>(3, rng);
  batch.current_index[1] = 4;
  batch.goal_index[1] = 4;
  CHECK_THROWS_WITH_AS(policy.accumulate_gradients(batch), doctest::Contains("sample 1 has t_s = 4, t_g = 4"),
                       gcrl::Error);
  batch.goal_index[1] = horizon;
  CHECK_THROWS_WITH_AS(policy.accumulate_gradients(batch), doctest::Contains("t_g < 6"), gcrl::Error);
}

TEST_CASE("transformer policy: VICReg refuses a batch of one") {
  using Policy = TransformerPolicy<double, TinyEnv, TinyConfig<Decoding::Sequence, GoalMixing::Gated, true>>;
  Rng rng(6);
  Policy policy(rng);
  const auto batch = random_batch<Policy>(1, rng);
  CHECK_THROWS_WITH_AS(policy.accumulate_gradients(batch), doctest::Contains("at least 2"), gcrl::Error);
}

TEST_CASE("target network policy: acts with the EMA of the online weights") {
  using Inner = TransformerPolicy<double, TinyEnv, TinyConfig<Decoding::Sequence, GoalMixing::Gated, false>>;
  Rng rng(4);
  TargetNetworkPolicy<Inner> policy(rng);
  auto online = policy.parameters().values();
  auto target = policy.target_parameters().values();
  CHECK(std::equal(online.begin(), online.end(), target.begin()));
  std::vector<double> before(target.begin(), target.end());
  for (auto& value : online) value += 1.0;
  policy.after_optimizer_step();
  for (std::size_t i = 0; i < target.size(); ++i) CHECK(target[i] == doctest::Approx(before[i] + 0.01));
  // Acting uses the target: the online copy's history stays empty.
  const RowVec<double, 3> observation(0.1, 0.2, 0.3);
  const RowVec<double, 2> goal(1.0, 0.0);
  const auto acted = policy.logits(observation, goal);
  policy.target().reset_episode();
  const auto direct = policy.target().logits(observation, goal);
  CHECK((acted - direct).cwiseAbs().maxCoeff() == 0.0);
}
