// Uses the installed headers and the exported targets: a policy acts in a MuJoCo world, and
// a three-row dataset goes through a D4RL-layout HDF5 file and back (the gcrl::hdf5 component).
#include <cstdio>
#include <filesystem>

#include <gcrl/data/d4rl_hdf5.hpp>
#include <gcrl/gcsl.hpp>

int main() {
  using Env = gcrl::env::Discretized<gcrl::env::PointMass<gcrl::env::Layout::Rooms>>;
  Env env;
  gcrl::Rng rng(0);
  gcrl::nn::GcslMlpPolicy<float, Env::obs_dim, Env::goal_dim, Env::num_actions> policy(rng);
  const auto goal = env.sample_goal(rng);
  auto observation = env.reset(rng);
  for (int t = 0; t < 50; ++t)
    observation = env.step(policy.act(observation, goal, gcrl::ActionMode::Greedy, rng)).observation;
  std::printf("consumer: %s, %zu parameters, final distance %.3f\n", env.name(),
              policy.parameters().parameter_count(), Env::goal_distance(Env::achieved_goal(observation), goal));

  gcrl::data::OfflineDatasetBuilder<float> builder({.obs_dim = 2, .act_dim = 1, .next_observations = false});
  const Eigen::VectorXf none;
  for (int i = 0; i < 3; ++i)
    builder.add_transition(Eigen::Vector2f(i, -i), Eigen::Matrix<float, 1, 1>(0.5f), 1.0f, none, i == 2, false);
  const auto path = std::filesystem::temp_directory_path() / "gcrl_consumer.hdf5";
  gcrl::data::write_d4rl_hdf5(path, builder.build(), {{"algorithm", "consumer"}});
  const auto dataset = gcrl::data::read_d4rl_hdf5(path);
  std::filesystem::remove(path);
  const auto episodes = dataset.episodes();
  std::printf("consumer: %lld rows read back, %zu episode, return %.1f\n", static_cast<long long>(dataset.size()),
              episodes.size(), episodes.at(0).episode_return);
  return dataset.size() == 3 && episodes.size() == 1 && dataset.observations()(2, 1) == -2.0f ? 0 : 1;
}
