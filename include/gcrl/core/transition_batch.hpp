// A batch of (s, a, r, s', 1 − terminated) transitions, one row each: what a replay buffer
// (algo/replay_buffer.hpp) samples and an off-policy learner (nn/sac_agent.hpp) trains on. It
// lives in core/ so that both sides can name it without depending on each other.
#pragma once

#include "gcrl/core/tensor.hpp"

namespace gcrl {

template <class S, int ObsDim, int ActionDim>
struct TransitionBatch {
  Rows<S, ObsDim> observations;
  Rows<S, ActionDim> actions;
  Rows<S, 1> rewards;
  Rows<S, ObsDim> next_observations;
  Rows<S, 1> bootstrap;  // 1 − terminated: 0 where s' is terminal (no value after it)

  void resize(Eigen::Index rows) {
    observations.resize(rows, ObsDim);
    actions.resize(rows, ActionDim);
    rewards.resize(rows, 1);
    next_observations.resize(rows, ObsDim);
    bootstrap.resize(rows, 1);
  }
  int size() const { return static_cast<int>(observations.rows()); }
};

}  // namespace gcrl
