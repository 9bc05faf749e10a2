// Hindsight relabelling (GCSL, Ghosh et al. 2021): any state reached later in a trajectory
// is a goal that the actions before it achieved. A sample is a trajectory, a state index
// t_s and a later goal index t_g; its goal is φ(s_{t_g}) and its target action a_{t_s}.
#pragma once

#include <algorithm>
#include <cmath>

#include "gcrl/algo/trajectory_buffer.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/core/goal_conditioned_batch.hpp"

namespace gcrl::algo {

struct HindsightIndex {
  int trajectory;
  int state_index;  // t_s in [0, H − 2]
  int goal_index;   // t_g in [t_s + 1, H − 1]
};

// The reference sampler: t1 = ⌊u1·(H−1)⌋, t2 = ⌊u2·H⌋, t2 += 1 if they meet; t_s = min, t_g = max.
inline HindsightIndex sample_hindsight_index(Rng& rng, int buffer_size, int horizon) {
  const int trajectory = static_cast<int>(rng.below(std::uint64_t(buffer_size)));
  int t1 = static_cast<int>(std::floor(rng.uniform() * (horizon - 1)));
  int t2 = static_cast<int>(std::floor(rng.uniform() * horizon));
  if (t1 == t2) ++t2;
  return {trajectory, std::min(t1, t2), std::max(t1, t2)};
}

// Fills `batch` with `batch_size` relabelled samples drawn from `buffer`.
template <env::GoalEnv Env, class S, int ObsDim, int GoalDim>
void sample_hindsight_batch(const TrajectoryBuffer<ObsDim>& buffer, int batch_size, bool with_trajectories, Rng& rng,
                            GoalConditionedBatch<S, ObsDim, GoalDim>& batch) {
  static_assert(ObsDim == Env::obs_dim && GoalDim == Env::goal_dim);
  const int horizon = buffer.horizon();
  batch.resize(batch_size, horizon, with_trajectories);
  typename Env::Observation goal_state;
  for (int b = 0; b < batch_size; ++b) {
    const auto index = sample_hindsight_index(rng, buffer.size(), horizon);
    const float* state = buffer.state(index.trajectory, index.state_index);
    const float* goal_source = buffer.state(index.trajectory, index.goal_index);
    for (int i = 0; i < ObsDim; ++i) {
      batch.observations(b, i) = S(state[i]);
      goal_state[i] = double(goal_source[i]);
    }
    batch.goals.row(b) = Env::achieved_goal(goal_state).transpose().template cast<S>();
    batch.actions[std::size_t(b)] = buffer.action(index.trajectory, index.state_index);
    if (with_trajectories) {
      for (int t = 0; t < horizon; ++t) {
        for (int i = 0; i < ObsDim; ++i)
          batch.trajectories(Eigen::Index(b) * horizon + t, i) = S(buffer.state(index.trajectory, t)[i]);
        batch.trajectory_actions[std::size_t(b * horizon + t)] = buffer.action(index.trajectory, t);
      }
      batch.current_index[std::size_t(b)] = index.state_index;
      batch.goal_index[std::size_t(b)] = index.goal_index;
    }
  }
}

}  // namespace gcrl::algo
