// The intrinsic-reward arc: eq. 32 is zero exactly when the next latent equals the prediction;
// the wrapper replaces the reward and keeps the environment's success; the state encoder
// classifies every cell; the dynamics model reaches a stated next-cell accuracy on held-out
// gridworld data; both round-trip through safetensors checkpoints.
#include <doctest/doctest.h>

#include <filesystem>

#include "gcrl/env/discretized.hpp"
#include "gcrl/env/point_mass.hpp"
#include "gcrl/intrinsic.hpp"

namespace {
using gcrl::Rng;
using Grid = gcrl::env::GridWorld<10>;
namespace intrinsic = gcrl::intrinsic;

// A predictor that always predicts "one step up in y" (clamped), for the wrapper's test.
struct UpPredictor {
  gcrl::Vec<double, 2> predict_next(const Grid::Observation& o) const {
    return gcrl::Vec<double, 2>(o[0], std::min(o[1] + 1.0, 9.0));
  }
  static gcrl::Vec<double, 2> latent(const Grid::Observation& o) { return o.head<2>(); }
};
}  // namespace

TEST_CASE("Intrinsic reward (eq. 32): zero exactly when the next latent equals the prediction") {
  const gcrl::Vec<double, 2> predicted(3.0, 4.0);
  CHECK(gcrl::algo::intrinsic_reward(predicted, gcrl::Vec<double, 2>(3.0, 4.0), false) == 0.0);
  CHECK(gcrl::algo::intrinsic_reward(predicted, gcrl::Vec<double, 2>(4.0, 4.0), false) == -1.0);
  CHECK(gcrl::algo::intrinsic_reward(predicted, gcrl::Vec<double, 2>(2.0, 6.0), false) == -5.0);
  CHECK(gcrl::algo::intrinsic_reward(predicted, gcrl::Vec<double, 2>(2.0, 6.0), true) == 0.0);  // done step
  Rng rng(1);
  for (int i = 0; i < 100; ++i) {
    gcrl::Vec<double, 64> z, z_hat;
    for (int k = 0; k < 64; ++k) z[k] = z_hat[k] = rng.normal();
    CHECK(gcrl::algo::intrinsic_reward(z_hat, z, false) == 0.0);
    z[static_cast<int>(rng.below(64))] += 1e-3;
    CHECK(gcrl::algo::intrinsic_reward(z_hat, z, false) < 0.0);
  }
}

TEST_CASE("IntrinsicReward: replaces the reward, keeps termination and success") {
  static_assert(gcrl::env::Environment<gcrl::algo::IntrinsicReward<Grid, UpPredictor>>);
  UpPredictor predictor;
  gcrl::algo::IntrinsicReward<Grid, UpPredictor> env(Grid{}, predictor);
  Rng rng(4);
  int checked = 0;
  for (int episode = 0; episode < 30; ++episode) {
    auto observation = env.reset(rng);
    for (bool done = false; !done;) {
      const int action = static_cast<int>(rng.below(4));
      const auto before = observation;
      const auto result = env.step(action);
      done = result.terminated || result.truncated;
      const gcrl::Vec<double, 2> expected(before[0], std::min(before[1] + 1.0, 9.0));
      if (done) {
        CHECK(result.reward == 0.0);
        CHECK(env.last_step_succeeded() == result.terminated);
        CHECK(env.last_extrinsic_reward() == (result.terminated ? 1.0 : 0.0));
      } else {
        CHECK(result.reward == doctest::Approx(-(expected - result.observation.head<2>()).squaredNorm()));
        CHECK((result.reward == 0.0) == (expected == result.observation.head<2>()));
        ++checked;
      }
      observation = result.observation;
    }
  }
  CHECK(checked > 100);
}

TEST_CASE("State encoder: classifies every cell after the reference's 300 steps") {
  Rng rng(5);
  intrinsic::GridEncoder<10> encoder(rng);
  const double loss = intrinsic::fit_encoder<10>(encoder, 300, 32, 1e-3, rng);
  const double accuracy = intrinsic::encoder_accuracy<10>(encoder);
  MESSAGE("encoder: loss " << loss << ", accuracy " << accuracy);
  CHECK(accuracy >= 0.99);

  const auto path = std::filesystem::temp_directory_path() / "gcrl_test_encoder.safetensors";
  gcrl::nn::save_weights(path, encoder);
  Rng other(6);
  intrinsic::GridEncoder<10> loaded(other);
  gcrl::nn::load_weights(path, loaded);
  Grid::Observation observation(2, 7, 0, 0);
  CHECK(loaded.encode(Grid::board(observation)) == encoder.encode(Grid::board(observation)));
  std::filesystem::remove(path);
}

TEST_CASE("Dynamics model: next-cell accuracy on held-out gridworld data") {
  Rng data_rng(7);
  const intrinsic::ShortestPathBehaviour<10> behaviour{0.2};
  const auto train = intrinsic::collect_transitions<10>(20'000, behaviour, data_rng);
  const auto held_out = intrinsic::collect_transitions<10>(5'000, behaviour, data_rng);
  const auto expert = intrinsic::collect_transitions<10>(5'000, intrinsic::ShortestPathBehaviour<10>{0.0}, data_rng);
  Rng rng(8);
  intrinsic::GridDynamicsModel<10> model(rng, 0.1);
  // 30 epochs of 20k pairs (19k Adam steps from 5e-3 annealed to 0, about 2 s).
  const double loss = intrinsic::fit_dynamics_model<10>(model, train, intrinsic::FitConfig{30, 32, 5e-3}, rng);
  const double accuracy = intrinsic::next_cell_accuracy<10>(model, held_out);
  const double expert_accuracy = intrinsic::next_cell_accuracy<10>(model, expert);
  MESSAGE("dynamics model: loss " << loss << ", held-out next-cell accuracy " << accuracy
                                  << " (noisy behaviour), " << expert_accuracy << " (noise-free path)");
  // With ε = 0.2 a random action matches the path's move at most a quarter of the time (more
  // at the walls), so about 0.85 is the ceiling on behaviour data. Measured: 0.84 and 0.98.
  CHECK(accuracy >= 0.80);
  CHECK(expert_accuracy >= 0.95);

  const auto path = std::filesystem::temp_directory_path() / "gcrl_test_dynamics.safetensors";
  gcrl::nn::save_weights(path, model);
  Rng other(9);
  intrinsic::GridDynamicsModel<10> loaded(other, 0.1);
  gcrl::nn::load_weights(path, loaded);
  CHECK(intrinsic::next_cell_accuracy<10>(loaded, held_out) == accuracy);
  std::filesystem::remove(path);
}

// ---- beyond the gridworld: a GoalEnv as a sparse-reward task, continuous latents ----------

namespace {
using EmptyPointMass = gcrl::env::Discretized<gcrl::env::PointMass<gcrl::env::Layout::Empty>>;
using EmptyTask = gcrl::env::GoalReaching<EmptyPointMass>;

// Full force toward the goal on each axis (digit 2: +1, 0: −1, 1: none), with ε-uniform noise.
struct TowardGoal {
  double epsilon = 0.0;
  int operator()(const EmptyTask::Observation& observation, Rng& rng) const {
    if (epsilon > 0 && rng.uniform() < epsilon) return int(rng.below(EmptyTask::num_actions));
    int action = 0, place = 1;
    for (int d = 0; d < 2; ++d) {
      const double gap = observation[2 + d] - observation[d];
      action += (gap > 0.02 ? 2 : gap < -0.02 ? 0 : 1) * place;
      place *= 3;
    }
    return action;
  }
};
}  // namespace

TEST_CASE("GoalReaching: reward 1 and termination on reaching the goal, truncation after 50 steps") {
  static_assert(gcrl::env::Environment<EmptyTask> && gcrl::env::DiscreteActions<EmptyTask>);
  static_assert(EmptyTask::obs_dim == 4 && EmptyTask::num_actions == 9);
  Rng rng(3);
  EmptyTask task;
  int reached = 0;
  for (int episode = 0; episode < 20; ++episode) {
    auto observation = task.reset(rng);
    CHECK(EmptyTask::goal_of(observation) == task.goal());
    for (int t = 1;; ++t) {
      const auto result = task.step(TowardGoal{}(observation, rng));
      const double distance = (EmptyTask::goal_of(result.observation) - result.observation.head<2>()).norm();
      CHECK(result.reward == (distance < EmptyPointMass::success_threshold ? 1.0 : 0.0));
      CHECK(task.last_step_succeeded() == (result.reward == 1.0));
      CHECK(result.terminated == task.last_step_succeeded());
      CHECK(result.truncated == (!result.terminated && t == 50));
      observation = result.observation;
      if (result.terminated || result.truncated) {
        reached += result.terminated;
        break;
      }
    }
  }
  MESSAGE("toward-goal behaviour reached " << reached << " of 20 goals");
  CHECK(reached >= 18);
  // With no force the ball stays at its start, so the episode runs out unless the goal is there.
  task.reset(rng);
  int steps = 0;
  for (bool done = false; !done;) {
    const auto result = task.step(4);  // digits (1, 1): no force
    ++steps;
    done = result.terminated || result.truncated;
    if (done) CHECK(result.truncated);
  }
  CHECK(steps == 50);
  CHECK_THROWS_AS(EmptyTask(EmptyPointMass{}, 0), gcrl::Error);
}

TEST_CASE("Displacement model: predicts the point mass's next position from (z, g) without actions") {
  Rng data_rng(11);
  const TowardGoal behaviour{0.2};
  const auto train = intrinsic::collect_displacements<EmptyPointMass>(20'000, behaviour, data_rng);
  const auto held_out = intrinsic::collect_displacements<EmptyPointMass>(5'000, behaviour, data_rng);
  Rng rng(12);
  intrinsic::DisplacementModel<EmptyPointMass> model(rng, 2.0, 0.02);
  const double loss = intrinsic::fit_displacement_model<EmptyPointMass>(model, train, intrinsic::FitConfig{5, 32, 3e-3}, rng);
  const auto error = intrinsic::displacement_error<EmptyPointMass>(model, held_out);
  MESSAGE("displacement model: loss " << loss << ", held-out RMS step error " << error.model_rms
                                      << " against " << error.no_motion_rms << " for no motion");
  // The velocity is not in (z, g) and a fifth of the actions are random, so the step is not a
  // function of the input; the model must still explain most of it.
  CHECK(error.model_rms < 0.6 * error.no_motion_rms);  // measured: 0.031 against 0.057

  // As eq. 32's predictor: ẑ = z + predicted step, and the reward is −‖ẑ − z'‖² ≤ 0, zero on
  // the step that ends the episode; the task's success passes through.
  const intrinsic::DisplacementPredictor<EmptyPointMass> predictor{&model};
  intrinsic::IntrinsicGoalReaching<EmptyPointMass> task(EmptyTask{}, predictor);
  auto observation = task.reset(rng);
  CHECK(predictor.latent(observation) == observation.head<2>());
  int successes = 0;
  for (int t = 0; t < 500; ++t) {
    const auto expected = predictor.predict_next(observation);
    const auto result = task.step(TowardGoal{}(observation, rng));
    const bool ended = result.terminated || result.truncated;
    CHECK(result.reward == doctest::Approx(ended ? 0.0 : -(expected - result.observation.head<2>()).squaredNorm()));
    CHECK(result.terminated == task.last_step_succeeded());
    successes += task.last_step_succeeded();
    observation = ended ? task.reset(rng) : result.observation;
  }
  CHECK(successes > 0);
}
