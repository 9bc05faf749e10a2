// Generalised advantage estimation (Schulman et al. 2016, eq. 11–16), as cleanRL's PPO
// computes it over a rollout of T steps of E environments stepped together.
//
// Arrays are T × E, flattened as t·E + e. ended[t·E + e] is 1 when the transition taken at
// step t ended its episode (terminated or truncated); the value after it is then not
// bootstrapped. next_values[e] = V(s_T) for environment e, the state after the rollout.
//   δ_t = r_t + γ·(1 − ended_t)·V(s_{t+1}) − V(s_t)
//   A_t = δ_t + γλ·(1 − ended_t)·A_{t+1},    returns R_t = A_t + V(s_t)
#pragma once

#include <cassert>
#include <cstddef>
#include <span>

namespace gcrl::algo {

inline void compute_gae(std::span<const double> rewards, std::span<const double> values, std::span<const double> ended,
                        std::span<const double> next_values, double gamma, double lambda,
                        std::span<double> advantages, std::span<double> returns) {
  const std::size_t num_envs = next_values.size();
  assert(num_envs > 0 && rewards.size() % num_envs == 0);
  assert(values.size() == rewards.size() && ended.size() == rewards.size());
  assert(advantages.size() == rewards.size() && returns.size() == rewards.size());
  const std::size_t num_steps = rewards.size() / num_envs;
  for (std::size_t e = 0; e < num_envs; ++e) {
    double next_value = next_values[e];
    double next_advantage = 0.0;
    for (std::size_t t = num_steps; t-- > 0;) {
      const std::size_t i = t * num_envs + e;
      const double continues = 1.0 - ended[i];
      const double delta = rewards[i] + gamma * continues * next_value - values[i];
      next_advantage = delta + gamma * lambda * continues * next_advantage;
      advantages[i] = next_advantage;
      returns[i] = next_advantage + values[i];
      next_value = values[i];
    }
  }
}

}  // namespace gcrl::algo
