// Physics facts, bounds and determinism of the GCSL point-mass environments.
#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/mujoco_model.hpp"
#include "gcrl/env/point_mass.hpp"

namespace {

using gcrl::Rng;
using gcrl::env::Layout;
using gcrl::env::PointMass;
using Empty = PointMass<Layout::Empty>;
using Rooms = PointMass<Layout::Rooms>;
using V2 = gcrl::Vec<double, 2>;

constexpr double ball_radius = 0.05;
constexpr double wall_radius = 0.03;
// MuJoCo's soft contacts (default solref 0.02 1, solimp 0.9 0.95 0.001) let the ball sink
// about 7 mm into a wall on impact at full speed, and 1.3 mm while it keeps pushing.
constexpr double contact_tolerance = 0.01;
constexpr double resting_tolerance = 0.0025;
constexpr double outer_limit = 0.6 - wall_radius - ball_radius;  // 0.52

template <class Env>
void place(Env& env, V2 position, V2 velocity = V2::Zero()) {
  typename Env::PhysicsState state;
  state.qpos = position;
  state.qvel = velocity;
  env.set_state(state);
}

// Saturated proportional controller: drives the ball towards `target`.
template <class Env>
V2 drive_to(Env& env, V2 target, int steps) {
  for (int i = 0; i < steps; ++i) {
    const V2 error = target - env.observation();
    const V2 action = (10.0 * error).cwiseMax(-1.0).cwiseMin(1.0);
    env.step(action);
  }
  return env.observation();
}

template <class Env>
V2 push(Env& env, V2 action, int steps) {
  for (int i = 0; i < steps; ++i) env.step(action);
  return env.observation();
}

template <class Env>
std::vector<V2> random_rollout(Env& env, Rng& rng, int episodes, int horizon) {
  std::vector<V2> trajectory;
  for (int e = 0; e < episodes; ++e) {
    trajectory.push_back(env.reset(rng));
    trajectory.push_back(env.sample_goal(rng));
    for (int t = 0; t < horizon; ++t) {
      const V2 action(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
      trajectory.push_back(env.step(action).observation);
    }
  }
  return trajectory;
}

}  // namespace

TEST_CASE("point mass: concepts, names and shared model") {
  static_assert(gcrl::env::GoalEnv<Empty>);
  static_assert(gcrl::env::GoalEnv<Rooms>);
  static_assert(gcrl::env::ContinuousActions<Rooms>);
  static_assert(Empty::obs_dim == 2 && Empty::goal_dim == 2 && Empty::action_dim == 2);
  CHECK(std::string(Empty().name()) == "pointmass-empty");
  CHECK(std::string(Rooms().name()) == "pointmass-rooms");
  Rooms a, b;
  Empty e;
  CHECK(a.model() == b.model());  // one mjModel per environment type
  CHECK(a.data() != b.data());    // one mjData per instance
  CHECK(e.model() != a.model());
  CHECK(a.model()->ngeom == 1 + 4 + 6);
  CHECK(e.model()->ngeom == 1 + 4);
  CHECK(a.model()->opt.timestep == doctest::Approx(0.01));
  CHECK(a.model()->opt.integrator == mjINT_EULER);
  CHECK(a.model()->body_mass[1] == doctest::Approx(0.01));
  CHECK(a.model()->dof_damping[0] == doctest::Approx(1.0));
  CHECK(a.model()->actuator_ctrllimited[0] == 1);
}

TEST_CASE("mujoco model: a malformed MJCF throws gcrl::Error with MuJoCo's message") {
  bool thrown = false;
  try {
    gcrl::env::load_model_from_xml("<mujoco><worldbody><bogus/></worldbody></mujoco>", "bad.xml");
  } catch (const gcrl::Error& error) {
    thrown = true;
    const std::string message = error.what();
    CHECK(message.find("bad.xml") != std::string::npos);
    CHECK(message.find("bogus") != std::string::npos);
  }
  CHECK(thrown);
}

TEST_CASE("mujoco model: SimData copies deeply and moves") {
  gcrl::env::SimData original(Empty::shared_model());
  original->qpos[0] = 0.25;
  original->qvel[1] = -0.5;
  gcrl::env::SimData copy(original);
  CHECK(copy.get() != original.get());
  CHECK(copy->qpos[0] == 0.25);
  CHECK(copy->qvel[1] == -0.5);
  copy->qpos[0] = 0.0;
  CHECK(original->qpos[0] == 0.25);
  mjData* raw = original.get();
  gcrl::env::SimData moved(std::move(original));
  CHECK(moved.get() == raw);
  copy = moved;
  CHECK(copy->qpos[0] == 0.25);
  CHECK(copy.get() != moved.get());
}

TEST_CASE("point mass: velocity decays under joint damping with no force") {
  Empty env;
  place(env, V2(0.0, 0.0), V2(1.0, -0.5));
  // MuJoCo's Euler integrator applies damping implicitly: v <- v * m / (m + h b) per step.
  const double m = 0.01, b = 1.0, h = 0.01;
  const double per_physics_step = m / (m + h * b);  // 0.5
  mjData* d = env.data();
  d->ctrl[0] = d->ctrl[1] = 0.0;
  double v = d->qvel[0];
  for (int i = 0; i < 5; ++i) {
    mj_step(env.model(), d);
    CHECK(d->qvel[0] == doctest::Approx(v * per_physics_step).epsilon(1e-9));
    v = d->qvel[0];
  }
  // One environment step (frame skip 5) from a known velocity.
  place(env, V2(0.0, 0.0), V2(1.0, -0.5));
  env.step(V2::Zero());
  const double expected = std::pow(per_physics_step, 5);
  CHECK(env.state().qvel.x() == doctest::Approx(expected).epsilon(1e-9));
  CHECK(env.state().qvel.y() == doctest::Approx(-0.5 * expected).epsilon(1e-9));
  // The continuous-time decay exp(-b/m t) over 0.05 s is 0.0067; the implicit Euler
  // discretisation (1/2)^5 = 0.031 is of the same (fast) order: the ball stops within a step.
  CHECK(expected < 0.05);
  CHECK(std::exp(-b / m * 5 * h) < 0.05);
  // Position moved by sum of the per-step velocities times h.
  const double travelled = h * (0.5 + 0.25 + 0.125 + 0.0625 + 0.03125);
  CHECK(env.observation().x() == doctest::Approx(travelled).epsilon(1e-9));
}

TEST_CASE("point mass: terminal speed under full force is force / damping") {
  Empty env;
  place(env, V2(-0.45, -0.45));
  push(env, V2(1.0, 1.0), 4);
  const V2 before = env.observation();
  env.step(V2(1.0, 1.0));
  const V2 after = env.observation();
  CHECK(env.state().qvel.x() == doctest::Approx(1.0).epsilon(1e-6));
  CHECK(env.state().qvel.y() == doctest::Approx(1.0).epsilon(1e-6));
  CHECK((after - before).x() == doctest::Approx(0.05).epsilon(1e-6));
  // Actions beyond the box are clamped to the motor range.
  place(env, V2(0.0, 0.0));
  push(env, V2(7.0, -3.0), 5);
  CHECK(env.state().qvel.x() == doctest::Approx(1.0).epsilon(1e-6));
  CHECK(env.state().qvel.y() == doctest::Approx(-1.0).epsilon(1e-6));
}

TEST_CASE("point mass: outer walls block in both layouts") {
  auto check_walls = [](auto env) {
    const std::array<V2, 8> directions = {V2(1, 0), V2(-1, 0), V2(0, 1), V2(0, -1),
                                          V2(1, 1), V2(-1, 1), V2(1, -1), V2(-1, -1)};
    for (const V2& direction : directions) {
      // Start inside a room of either layout, at the room centre along the push direction.
      const V2 start = 0.3 * V2(direction.x() == 0 ? -1.0 : direction.x(),
                                direction.y() == 0 ? -1.0 : direction.y());
      place(env, start);
      double reached = 0.0;
      for (int i = 0; i < 100; ++i) {
        env.step(direction);
        reached = std::max(reached, env.observation().cwiseAbs().maxCoeff());
      }
      const double resting = env.observation().cwiseAbs().maxCoeff();
      CHECK(reached < outer_limit + contact_tolerance);
      CHECK(resting < outer_limit + resting_tolerance);
      CHECK(resting > outer_limit - resting_tolerance);  // it did reach the wall
    }
  };
  check_walls(Empty{});
  check_walls(Rooms{});
}

TEST_CASE("point mass rooms: every door is passable both ways") {
  Rooms env;
  // Room centres; neighbouring centres are aligned with the door between them.
  const std::array<V2, 4> centres = {V2(-0.3, -0.3), V2(0.3, -0.3), V2(0.3, 0.3), V2(-0.3, 0.3)};
  int passages = 0;
  for (int from = 0; from < 4; ++from) {
    for (int to : {(from + 1) % 4, (from + 3) % 4}) {
      place(env, centres[from]);
      const V2 reached = drive_to(env, centres[to], 40);
      CAPTURE(from);
      CAPTURE(to);
      CHECK((reached - centres[to]).norm() < 0.01);
      ++passages;
    }
  }
  CHECK(passages == 8);
}

TEST_CASE("point mass rooms: wall segments between the doors block") {
  Rooms env;
  const double inner_limit = wall_radius + ball_radius;  // 0.08 from the wall line
  int blocked = 0;
  for (double sx : {-1.0, 1.0}) {
    for (double sy : {-1.0, 1.0}) {
      // Push across the y = 0 wall at |x| = 0.5 (outer segment) and 0.1 (centre segment).
      for (double ax : {0.5, 0.1}) {
        place(env, V2(sx * ax, sy * 0.3));
        double deepest = 1.0;
        for (int i = 0; i < 100; ++i) deepest = std::min(deepest, sy * env.step(V2(0.0, -sy)).observation.y());
        CHECK(deepest > inner_limit - contact_tolerance);
        CHECK(sy * env.observation().y() > inner_limit - resting_tolerance);
        CHECK(sy * env.observation().y() < inner_limit + resting_tolerance);
        ++blocked;
      }
      // Push across the x = 0 wall at |y| = 0.5 and 0.1.
      for (double ay : {0.5, 0.1}) {
        place(env, V2(sx * 0.3, sy * ay));
        double deepest = 1.0;
        for (int i = 0; i < 100; ++i) deepest = std::min(deepest, sx * env.step(V2(-sx, 0.0)).observation.x());
        CHECK(deepest > inner_limit - contact_tolerance);
        CHECK(sx * env.observation().x() > inner_limit - resting_tolerance);
        CHECK(sx * env.observation().x() < inner_limit + resting_tolerance);
        ++blocked;
      }
    }
  }
  CHECK(blocked == 16);
  // The diagonal through the centre is blocked by the cross of walls, free in Empty.
  place(env, V2(-0.3, -0.3));
  CHECK((drive_to(env, V2(0.3, 0.3), 60) - V2(0.3, 0.3)).norm() > 0.3);
  Empty empty;
  place(empty, V2(-0.3, -0.3));
  CHECK((drive_to(empty, V2(0.3, 0.3), 60) - V2(0.3, 0.3)).norm() < 0.01);
}

TEST_CASE("point mass: starts lie in [-0.33, -0.27]^2 at rest") {
  Rooms env;
  Rng rng(7);
  V2 low = V2::Constant(1.0), high = V2::Constant(-1.0);
  for (int i = 0; i < 2000; ++i) {
    const V2 start = env.reset(rng);
    CHECK((start.array() >= -0.33).all());
    CHECK((start.array() <= -0.27).all());
    CHECK(env.state().qvel.isZero());
    low = low.cwiseMin(start);
    high = high.cwiseMax(start);
  }
  CHECK((low.array() < -0.329).all());
  CHECK((high.array() > -0.271).all());
}

TEST_CASE("point mass: goals lie on the 50 x 50 grid over [-0.56, 0.56]^2 and cover it") {
  Rooms env;
  Rng rng(11);
  constexpr int n = 50;
  constexpr int draws = 100000;
  std::vector<int> counts(n * n, 0);
  bool all_on_grid = true;
  for (int i = 0; i < draws; ++i) {
    const V2 goal = env.sample_goal(rng);
    std::array<int, 2> cell{};
    for (int k = 0; k < 2; ++k) {
      const double index = (goal[k] + 0.56) / (1.12 / (n - 1));
      cell[k] = static_cast<int>(std::lround(index));
      all_on_grid = all_on_grid && std::abs(index - cell[k]) < 1e-9 && cell[k] >= 0 && cell[k] < n;
    }
    if (all_on_grid) ++counts[cell[0] * n + cell[1]];
  }
  CHECK(all_on_grid);
  CHECK(Rooms::grid_coordinate(0) == doctest::Approx(-0.56));
  CHECK(Rooms::grid_coordinate(n - 1) == doctest::Approx(0.56));
  CHECK(*std::min_element(counts.begin(), counts.end()) > 0);
  const double expected = static_cast<double>(draws) / (n * n);
  double chi_square = 0.0;
  for (int count : counts) chi_square += (count - expected) * (count - expected) / expected;
  // 2499 degrees of freedom: mean 2499, standard deviation about 71.
  INFO("goal grid chi-square " << chi_square << " (df 2499)");
  CHECK(chi_square < 2499 + 5 * 71);
  CHECK(chi_square > 2499 - 5 * 71);
}

TEST_CASE("point mass: goal helpers") {
  const V2 observation(0.1, -0.2);
  CHECK(Rooms::achieved_goal(observation) == observation);
  CHECK(Rooms::goal_distance(V2(0.0, 0.0), V2(0.3, 0.4)) == doctest::Approx(0.5));
  CHECK(Rooms::success_threshold == 0.08);
  Rooms env;
  Rng rng(0);
  env.reset(rng);
  const auto result = env.step(V2(1.0, 0.0));
  CHECK(result.reward == 0.0);
  CHECK_FALSE(result.terminated);
  CHECK_FALSE(result.truncated);
}

TEST_CASE("point mass: the same seed gives the same trajectory") {
  Rooms a, b;
  Rng rng_a(42), rng_b(42), rng_c(43);
  const auto first = random_rollout(a, rng_a, 20, 50);
  const auto second = random_rollout(b, rng_b, 20, 50);
  CHECK(first == second);  // bit for bit
  Rooms c;
  CHECK(random_rollout(c, rng_c, 20, 50) != first);
  // The random rollouts do reach the walls (so contacts are part of what is compared).
  double farthest = 0.0;
  for (const V2& p : first) farthest = std::max(farthest, p.cwiseAbs().maxCoeff());
  CHECK(farthest > 0.3);
}

TEST_CASE("point mass: state() / set_state() and copies resume bit for bit") {
  Rooms env;
  Rng rng(5);
  env.reset(rng);
  for (int t = 0; t < 30; ++t) env.step(V2(1.0, rng.uniform(-1.0, 1.0)));  // into the wall
  const auto checkpoint = env.state();
  Rooms copy = env;
  std::vector<V2> original, resumed, copied;
  std::vector<V2> actions;
  for (int t = 0; t < 40; ++t) actions.emplace_back(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
  for (const V2& a : actions) original.push_back(env.step(a).observation);
  for (const V2& a : actions) copied.push_back(copy.step(a).observation);
  env.set_state(checkpoint);
  CHECK(env.state() == checkpoint);
  for (const V2& a : actions) resumed.push_back(env.step(a).observation);
  CHECK(original == resumed);
  CHECK(original == copied);
}
