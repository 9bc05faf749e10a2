#include <doctest/doctest.h>

#include <map>
#include <vector>

#include "gcrl/algo/hindsight.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/point_mass.hpp"

using namespace gcrl;
using namespace gcrl::algo;

TEST_CASE("trajectory buffer: FIFO replacement of whole trajectories") {
  TrajectoryBuffer<2> buffer(3, 4);
  auto add = [&](float tag) {
    std::vector<float> states(8, tag);
    std::vector<int> actions{int(tag), 1, 2, 3};
    buffer.add(states, actions);
  };
  add(0);
  add(1);
  CHECK(buffer.size() == 2);
  add(2);
  add(3);  // replaces trajectory 0, the oldest
  CHECK(buffer.size() == 3);
  CHECK(buffer.trajectories_added() == 4);
  CHECK(buffer.state(0, 2)[1] == 3.0f);
  CHECK(buffer.action(0, 0) == 3);
  CHECK(buffer.state(1, 0)[0] == 1.0f);
  CHECK_THROWS_AS(buffer.add(std::vector<float>(6), std::vector<int>(4)), gcrl::Error);
}

TEST_CASE("hindsight indices: t_s < t_g with the reference sampler's distribution") {
  // Reference: t1 = ⌊u1(H−1)⌋, t2 = ⌊u2 H⌋, t2 += 1 on a tie; (min, max). For i < j:
  // P(i, j) = [1 + (j ≤ H−2) + (j = i+1)] / ((H−1)·H).
  constexpr int horizon = 5;
  Rng rng(7);
  std::map<std::pair<int, int>, int> counts;
  constexpr int draws = 400'000;
  int out_of_range = 0;
  for (int n = 0; n < draws; ++n) {
    const auto index = sample_hindsight_index(rng, 10, horizon);
    out_of_range += index.state_index < 0 || index.state_index >= index.goal_index ||
                    index.goal_index > horizon - 1 || index.trajectory < 0 || index.trajectory >= 10;
    ++counts[{index.state_index, index.goal_index}];
  }
  CHECK(out_of_range == 0);
  double chi_square = 0;
  int cells = 0;
  for (int i = 0; i < horizon; ++i)
    for (int j = i + 1; j < horizon; ++j) {
      const double p = (1.0 + (j <= horizon - 2) + (j == i + 1)) / ((horizon - 1) * horizon);
      const double expected = p * draws;
      const double observed = counts[{i, j}];
      chi_square += (observed - expected) * (observed - expected) / expected;
      ++cells;
    }
  CHECK(cells == 10);
  CHECK(chi_square < 30.0);  // 9 degrees of freedom: p < 0.001 above 27.9
}

TEST_CASE("hindsight batch: goal = φ(s_{t_g}), target = a_{t_s}, taken from the same trajectory") {
  using Env = env::Discretized<env::PointMass<env::Layout::Empty>>;
  TrajectoryBuffer<2> buffer(4, 6);
  for (int k = 0; k < 4; ++k) {
    std::vector<float> states;
    std::vector<int> actions;
    for (int t = 0; t < 6; ++t) {
      states.push_back(float(k));        // x identifies the trajectory
      states.push_back(float(t) / 10);   // y identifies the time step
      actions.push_back(10 * k + t);
    }
    buffer.add(states, actions);
  }
  Rng rng(3);
  GoalConditionedBatch<double, 2, 2> batch;
  sample_hindsight_batch<Env>(buffer, 64, true, rng, batch);
  REQUIRE(batch.size() == 64);
  for (int b = 0; b < 64; ++b) {
    const int k = int(batch.observations(b, 0));
    const int ts = int(std::lround(batch.observations(b, 1) * 10));
    const int tg = int(std::lround(batch.goals(b, 1) * 10));
    CHECK(batch.goals(b, 0) == k);
    CHECK(ts < tg);
    CHECK(batch.actions[std::size_t(b)] == 10 * k + ts);
    CHECK(batch.current_index[std::size_t(b)] == ts);
    CHECK(batch.goal_index[std::size_t(b)] == tg);
    CHECK(batch.trajectories(b * 6 + 3, 1) == doctest::Approx(0.3));
  }
}
