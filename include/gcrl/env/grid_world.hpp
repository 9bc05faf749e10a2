// GridWorld<N>: the report's goal-reaching gridworld (SPEC.md Arc 3; reference §4.1,
// M:gcrl_intrinsic/custom_gym/envs/simple_grid.py), N × N cells, 10 × 10 by default.
//
// reset draws the start and the goal uniformly over the cells, distinct. Four actions move one
// cell, clamped to the grid: 0: y − 1, 1: y + 1, 2: x − 1, 3: x + 1. Reaching the goal gives
// reward +1 and terminates; otherwise the reward is 0 and the episode is truncated after
// 2N steps. The observation is (x, y, goal x, goal y) as doubles, the raw integers the
// reference's actor and critic see. board() is the one-hot view of the agent's cell (index
// y·N + x) that the state encoder reads.
//
// It is also a GoalEnv: the achieved goal is the cell (x, y), distances are Euclidean in
// cells and success is being on the goal cell. The episode's goal is the one drawn by reset
// (it is part of the observation); sample_goal draws a cell for callers that want one.
#pragma once

#include <algorithm>
#include <cassert>
#include <cstdint>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/goal_env.hpp"

namespace gcrl::env {

template <int N = 10>
class GridWorld {
  static_assert(N >= 2, "a gridworld needs at least two cells per side (start and goal are distinct)");

 public:
  static constexpr int size = N;
  static constexpr int num_cells = N * N;
  static constexpr int obs_dim = 4;
  static constexpr int goal_dim = 2;
  static constexpr int num_actions = 4;
  static constexpr int max_episode_steps = 2 * N;
  static constexpr double success_threshold = 0.5;  // cells: only the goal cell itself

  using Observation = Vec<double, obs_dim>;
  using Goal = Vec<double, goal_dim>;
  using Action = int;
  using Board = Vec<double, num_cells>;

  struct Cell {
    int x = 0;
    int y = 0;
    friend bool operator==(const Cell&, const Cell&) = default;
  };

  const char* name() const { return "gridworld"; }

  Observation reset(Rng& rng) {
    const auto start = static_cast<int>(rng.below(num_cells));
    // Uniform over the other N² − 1 cells: skip the start's index.
    auto goal = static_cast<int>(rng.below(num_cells - 1));
    if (goal >= start) ++goal;
    agent_ = cell_of(start);
    goal_ = cell_of(goal);
    elapsed_ = 0;
    done_ = false;
    return observation();
  }

  StepResult<Observation> step(const Action& action) {
    assert(action >= 0 && action < num_actions);
    assert(!done_ && "GridWorld::step after the episode ended: call reset");
    agent_ = moved(agent_, action);
    ++elapsed_;
    StepResult<Observation> result;
    result.observation = observation();
    result.terminated = agent_ == goal_;
    result.reward = result.terminated ? 1.0 : 0.0;
    result.truncated = !result.terminated && elapsed_ >= max_episode_steps;
    done_ = result.terminated || result.truncated;
    return result;
  }

  // The cell one move away, clamped to the grid.
  static Cell moved(Cell cell, int action) {
    switch (action) {
      case 0: cell.y = std::max(cell.y - 1, 0); break;
      case 1: cell.y = std::min(cell.y + 1, N - 1); break;
      case 2: cell.x = std::max(cell.x - 1, 0); break;
      case 3: cell.x = std::min(cell.x + 1, N - 1); break;
      default: assert(false && "GridWorld: action out of range");
    }
    return cell;
  }

  Goal sample_goal(Rng& rng) const { return goal_of(cell_of(static_cast<int>(rng.below(num_cells)))); }
  static Goal achieved_goal(const Observation& observation) { return observation.template head<2>(); }
  static double goal_distance(const Goal& achieved, const Goal& goal) { return (achieved - goal).norm(); }

  // The agent's and the goal's cells of an observation.
  static Cell agent_cell(const Observation& observation) {
    return {static_cast<int>(observation[0]), static_cast<int>(observation[1])};
  }
  static Cell goal_cell(const Observation& observation) {
    return {static_cast<int>(observation[2]), static_cast<int>(observation[3])};
  }
  static int cell_index(Cell cell) { return cell.y * N + cell.x; }
  static Cell cell_of(int index) { return {index % N, index / N}; }
  static Goal goal_of(Cell cell) { return Goal(double(cell.x), double(cell.y)); }

  // One-hot view of the agent's cell, index y·N + x.
  static Board board(const Observation& observation) {
    Board one_hot = Board::Zero();
    one_hot[cell_index(agent_cell(observation))] = 1.0;
    return one_hot;
  }

  Observation observation() const { return Observation(agent_.x, agent_.y, goal_.x, goal_.y); }
  Cell agent() const { return agent_; }
  Cell goal() const { return goal_; }
  int elapsed_steps() const { return elapsed_; }

 private:
  Cell agent_{};
  Cell goal_{1, 0};
  int elapsed_ = 0;
  bool done_ = false;
};

static_assert(GoalEnv<GridWorld<>>);
static_assert(DiscreteGoalEnv<GridWorld<>>);

}  // namespace gcrl::env
