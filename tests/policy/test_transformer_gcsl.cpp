// The report's benchmark transformer (gated, with VICReg and the EMA target) trained by the
// same gcsl::train as the MLP: from a fixed seed, a short run on pointmass-empty reaches goals
// well above the random policy's rate.
#include <doctest/doctest.h>

#include "gcrl/gcsl.hpp"

using namespace gcrl;
using namespace gcrl::algo;

TEST_CASE("GCSL trains the gated transformer (+tgt +vr) above the random policy on pointmass-empty") {
  using Env = env::Discretized<env::PointMass<env::Layout::Empty>>;
  using Policy = nn::TargetNetworkPolicy<nn::TransformerPolicy<float, Env, nn::presets::Gated<true>>>;
  static_assert(GcslPolicyFor<Policy, Env>);
  Env env;
  Rng rng(0);
  Policy policy(rng);
  gcsl::Config config;
  config.total_steps = 4'000;
  config.explore_steps = 2'000;
  config.start_policy_steps = 1'000;
  config.eval_every = 4'000;
  config.eval_episodes = 50;
  config.batch_size = 128;
  config.updates_per_episode = 20;
  config.collection = ActionMode::Sample;
  const auto summary = gcsl::train(env, policy, config, rng);
  Rng random_rng(99);
  const auto random = evaluate_random(env, 200, config.horizon, random_rng);
  MESSAGE("random success ", random.success_ratio, ", gated transformer success ",
          summary.final_evaluation.success_ratio, " final distance ", summary.final_evaluation.final_distance);
  CHECK(summary.final_evaluation.success_ratio > random.success_ratio + 0.3);
  CHECK(summary.final_evaluation.final_distance < 0.6 * random.final_distance);
  CHECK_FALSE(collapsed(summary.final_evaluation, Env::num_actions));
}
