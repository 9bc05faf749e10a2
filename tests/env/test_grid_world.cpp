// GridWorld<N>: dynamics, clamping, truncation, reward and termination, the start/goal
// distribution, the one-hot board, and determinism.
#include <doctest/doctest.h>

#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/env/grid_world.hpp"

namespace {

using gcrl::Rng;
using Grid = gcrl::env::GridWorld<10>;

// Resets until the agent sits at `x, y` with the goal elsewhere (reset is the only way in).
Grid grid_with_agent_at(int x, int y, Rng& rng) {
  for (;;) {
    Grid env;
    env.reset(rng);
    if (env.agent() == Grid::Cell{x, y}) return env;
  }
}

}  // namespace

TEST_CASE("GridWorld: the four moves and clamping at the walls") {
  CHECK(Grid::moved({4, 4}, 0) == Grid::Cell{4, 3});
  CHECK(Grid::moved({4, 4}, 1) == Grid::Cell{4, 5});
  CHECK(Grid::moved({4, 4}, 2) == Grid::Cell{3, 4});
  CHECK(Grid::moved({4, 4}, 3) == Grid::Cell{5, 4});
  CHECK(Grid::moved({0, 0}, 0) == Grid::Cell{0, 0});
  CHECK(Grid::moved({0, 0}, 2) == Grid::Cell{0, 0});
  CHECK(Grid::moved({9, 9}, 1) == Grid::Cell{9, 9});
  CHECK(Grid::moved({9, 9}, 3) == Grid::Cell{9, 9});

  Rng rng(3);
  Grid env = grid_with_agent_at(0, 0, rng);
  const auto goal = env.goal();
  auto result = env.step(2);  // into the left wall: stays
  if (!result.terminated) {
    CHECK(result.observation[0] == 0.0);
    CHECK(result.observation[1] == 0.0);
    CHECK(result.observation[2] == goal.x);
    CHECK(result.observation[3] == goal.y);
    CHECK(result.reward == 0.0);
  }
}

TEST_CASE("GridWorld: +1 and termination on the goal, truncation after 2N steps") {
  Rng rng(11);
  // Walk straight to the goal: x first, then y. Never more than 18 moves on 10 x 10.
  for (int episode = 0; episode < 50; ++episode) {
    Grid env;
    auto observation = env.reset(rng);
    int steps = 0;
    gcrl::env::StepResult<Grid::Observation> result;
    do {
      const auto agent = Grid::agent_cell(observation);
      const auto goal = Grid::goal_cell(observation);
      const int action = agent.x < goal.x ? 3 : agent.x > goal.x ? 2 : agent.y < goal.y ? 1 : 0;
      result = env.step(action);
      observation = result.observation;
      ++steps;
      if (!result.terminated) {
        CHECK(result.reward == 0.0);
        CHECK_FALSE(result.truncated);
      }
    } while (!result.terminated);
    CHECK(result.reward == 1.0);
    CHECK_FALSE(result.truncated);
    CHECK(steps <= 18);
    CHECK(env.agent() == env.goal());
    CHECK(Grid::goal_distance(Grid::achieved_goal(observation), Grid::goal_of(env.goal())) < Grid::success_threshold);
  }

  // Bounce on a wall away from the goal: truncated exactly at step 20, never terminated.
  for (int episode = 0; episode < 20; ++episode) {
    Grid env;
    env.reset(rng);
    const int away = env.goal().x > env.agent().x ? 2 : 3;
    if (env.goal().x == env.agent().x) continue;  // pushing along x never reaches it otherwise
    for (int t = 1; t <= Grid::max_episode_steps; ++t) {
      const auto result = env.step(away);
      CHECK_FALSE(result.terminated);
      CHECK(result.reward == 0.0);
      CHECK(result.truncated == (t == Grid::max_episode_steps));
    }
  }
}

TEST_CASE("GridWorld: start and goal are uniform and distinct") {
  Rng rng(5);
  std::vector<int> start_counts(Grid::num_cells, 0), goal_counts(Grid::num_cells, 0);
  constexpr int draws = 40'000;
  for (int i = 0; i < draws; ++i) {
    Grid env;
    const auto observation = env.reset(rng);
    const auto agent = Grid::agent_cell(observation);
    const auto goal = Grid::goal_cell(observation);
    REQUIRE_FALSE(agent == goal);
    CHECK((agent.x >= 0 && agent.x < 10 && agent.y >= 0 && agent.y < 10));
    CHECK((goal.x >= 0 && goal.x < 10 && goal.y >= 0 && goal.y < 10));
    ++start_counts[Grid::cell_index(agent)];
    ++goal_counts[Grid::cell_index(goal)];
  }
  // 400 expected per cell; a chi-square over 99 degrees of freedom stays far below 200.
  auto chi_square = [&](const std::vector<int>& counts) {
    const double expected = double(draws) / Grid::num_cells;
    double sum = 0.0;
    for (int c : counts) sum += (c - expected) * (c - expected) / expected;
    return sum;
  };
  CHECK(chi_square(start_counts) < 200.0);
  CHECK(chi_square(goal_counts) < 200.0);
}

TEST_CASE("GridWorld: the one-hot board and cell indices") {
  Grid::Observation observation(3, 7, 1, 2);
  const auto board = Grid::board(observation);
  CHECK(board.sum() == 1.0);
  CHECK(board[7 * 10 + 3] == 1.0);
  for (int i = 0; i < Grid::num_cells; ++i) CHECK(Grid::cell_of(i) == Grid::cell_of(Grid::cell_index(Grid::cell_of(i))));
  CHECK(Grid::cell_of(Grid::cell_index({3, 7})) == Grid::Cell{3, 7});
}

TEST_CASE("GridWorld: the same seed gives the same trajectory") {
  auto trajectory = [](std::uint64_t seed) {
    Rng rng(seed);
    Rng actions(seed + 100);
    Grid env;
    std::vector<double> values;
    for (int episode = 0; episode < 5; ++episode) {
      auto observation = env.reset(rng);
      for (bool done = false; !done;) {
        for (int i = 0; i < 4; ++i) values.push_back(observation[i]);
        const auto result = env.step(static_cast<int>(actions.below(4)));
        observation = result.observation;
        values.push_back(result.reward);
        done = result.terminated || result.truncated;
      }
    }
    return values;
  };
  CHECK(trajectory(7) == trajectory(7));
  CHECK(trajectory(7) != trajectory(8));
}
