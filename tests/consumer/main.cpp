// Uses the installed headers and the exported target: a policy acts in a MuJoCo world.
#include <cstdio>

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
  return 0;
}
