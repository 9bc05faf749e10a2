// A training batch for a goal-conditioned policy: the current observations, the goals and
// the target actions; sequence policies also get each sample's whole trajectory and the
// indices of the current and goal states in it (hindsight relabelling fills both).
#pragma once

#include <vector>

#include "gcrl/core/tensor.hpp"

namespace gcrl {

template <class S, int ObsDim, int GoalDim>
struct GoalConditionedBatch {
  Rows<S, ObsDim> observations;   // B × ObsDim: s_{t_s}
  Rows<S, GoalDim> goals;         // B × GoalDim: the goal of each sample
  std::vector<int> actions;       // B: the target action a_{t_s}

  // Filled only for policies that declare `needs_trajectories`.
  int horizon = 0;                    // states per trajectory
  Rows<S, ObsDim> trajectories;       // (B·horizon) × ObsDim, trajectory b in rows [b·horizon, (b+1)·horizon)
  std::vector<int> current_index;     // B: t_s
  std::vector<int> goal_index;        // B: t_g
  std::vector<int> trajectory_actions; // B·horizon: a_t of each trajectory, for full decoding

  int size() const { return static_cast<int>(actions.size()); }

  void resize(int batch_size, int trajectory_length, bool with_trajectories) {
    observations.resize(batch_size, ObsDim);
    goals.resize(batch_size, GoalDim);
    actions.resize(static_cast<std::size_t>(batch_size));
    horizon = with_trajectories ? trajectory_length : 0;
    if (with_trajectories) {
      trajectories.resize(Eigen::Index(batch_size) * trajectory_length, ObsDim);
      current_index.resize(static_cast<std::size_t>(batch_size));
      goal_index.resize(static_cast<std::size_t>(batch_size));
      trajectory_actions.resize(static_cast<std::size_t>(batch_size) * static_cast<std::size_t>(trajectory_length));
    }
  }
};

}  // namespace gcrl
