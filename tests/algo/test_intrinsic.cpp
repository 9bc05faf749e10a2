// The intrinsic-reward arc: eq. 32 is zero exactly when the next latent equals the prediction;
// the wrapper replaces the reward and keeps the environment's success; the state encoder
// classifies every cell; the dynamics model reaches a stated next-cell accuracy on held-out
// gridworld data; both round-trip through safetensors checkpoints.
#include <doctest/doctest.h>

#include <filesystem>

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
