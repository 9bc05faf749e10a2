// Physics facts, reward and termination rules, the scripted controller's score and
// determinism of the Box2D lunar lander, and the GCSL goal variant built on it.
#include <doctest/doctest.h>

#include <box2d/box2d.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/lunar_goal.hpp"
#include "gcrl/env/lunar_heuristic.hpp"
#include "gcrl/env/lunar_lander.hpp"

namespace {

using gcrl::Rng;
using gcrl::env::LanderActions;
using gcrl::env::LanderTerrain;
using gcrl::env::LunarGoal;
using gcrl::env::LunarLander;
using gcrl::env::LunarLanderConfig;
using Discrete = gcrl::env::LunarLanderDiscrete;
using Continuous = gcrl::env::LunarLanderContinuous;
using Obs = Discrete::Observation;
using V2 = gcrl::Vec<double, 2>;

// obs[3] = vy (H/2) / FPS: one m/s of vertical speed in observation units.
constexpr double vy_per_metre_per_second = Discrete::world_height / 2 / Discrete::fps;
// Total mass (lander polygon at density 5 plus two legs at density 1), derived in the reference.
constexpr double total_mass = 4.817 + 2 * 0.0711;

// Moves the lander and both legs by (dx, dy), keeping angles and velocities.
template <class Env>
void translate(Env& env, double dx, double dy) {
  for (b2Body* body : {env.lander(), env.leg(0), env.leg(1)})
    body->SetTransform(body->GetPosition() + b2Vec2(float(dx), float(dy)), body->GetAngle());
}

struct Episode {
  double total_reward = 0.0;
  int length = 0;
  gcrl::env::StepResult<Obs> last;
  bool game_over = false;
};

template <class Env>
Episode heuristic_episode(Env& env, std::uint64_t seed) {
  Rng rng(seed);
  Obs observation = env.reset(rng);
  Episode episode;
  while (true) {
    episode.last = env.step(gcrl::env::lander_heuristic<Env>(observation));
    observation = episode.last.observation;
    episode.total_reward += episode.last.reward;
    ++episode.length;
    if (episode.last.terminated || episode.last.truncated) break;
  }
  episode.game_over = env.game_over();
  return episode;
}

// Observations and rewards of a rollout of uniform random actions (continuing past termination).
template <class Env>
std::vector<double> random_rollout(Env& env, std::uint64_t seed, int steps) {
  Rng rng(seed);
  std::vector<double> trace;
  auto record = [&](const Obs& observation) { trace.insert(trace.end(), observation.begin(), observation.end()); };
  record(env.reset(rng));
  for (int t = 0; t < steps; ++t) {
    typename Env::Action action;
    if constexpr (gcrl::env::DiscreteActions<Env>) action = static_cast<int>(rng.below(Env::num_actions));
    else action = V2(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
    const auto result = env.step(action);
    record(result.observation);
    trace.push_back(result.reward);
    trace.push_back(result.terminated ? 1.0 : 0.0);
  }
  return trace;
}

}  // namespace

TEST_CASE("lunar lander: concepts, constants and the bodies Gymnasium builds") {
  static_assert(gcrl::env::Environment<Discrete> && gcrl::env::DiscreteActions<Discrete>);
  static_assert(gcrl::env::Environment<Continuous> && gcrl::env::ContinuousActions<Continuous>);
  static_assert(Discrete::obs_dim == 8 && Discrete::num_actions == 4 && Continuous::action_dim == 2);
  static_assert(Continuous::action_low == -1.0 && Continuous::action_high == 1.0);
  static_assert(gcrl::env::Discretized<Continuous>::num_actions == 9);
  CHECK(std::string(Discrete().name()) == "lunar-lander");
  CHECK(std::string(Continuous().name()) == "lunar-lander-continuous");
  CHECK(Discrete::fps == 50.0);
  CHECK(Discrete::scale == 30.0);
  CHECK(Discrete::main_engine_power == 13.0);
  CHECK(Discrete::side_engine_power == 0.6);
  CHECK(Discrete::initial_random == 1000.0);
  CHECK(Discrete::world_width == doctest::Approx(20.0));
  CHECK(Discrete::world_height == doctest::Approx(13.3333333));
  CHECK(Discrete::helipad_x1 == doctest::Approx(8.0));
  CHECK(Discrete::helipad_x2 == doctest::Approx(12.0));
  CHECK(Discrete::velocity_iterations == 180);
  CHECK(Discrete::position_iterations == 60);
  CHECK(Discrete::max_episode_steps == 1000);

  Discrete env;
  CHECK(env.world() == nullptr);
  Rng rng(0);
  env.reset(rng);
  CHECK(env.world()->GetGravity().x == 0.0f);
  CHECK(env.world()->GetGravity().y == -10.0f);
  CHECK(env.world()->GetAllowSleeping());
  CHECK(env.world()->GetBodyCount() == 4);  // ground, lander, two legs (no particles)
  CHECK(env.world()->GetJointCount() == 2);
  CHECK(env.lander()->GetMass() == doctest::Approx(4.817).epsilon(1e-3));  // 0.9633 m² at density 5
  CHECK(env.leg(0)->GetMass() == doctest::Approx(0.0711).epsilon(1e-2));   // 4 x 16 px at density 1
  CHECK(env.lander()->GetLocalCenter().y == doctest::Approx(0.101).epsilon(1e-2));
  const b2Fixture* hull = env.lander()->GetFixtureList();
  CHECK(hull->GetFriction() == doctest::Approx(0.1));
  CHECK(hull->GetFilterData().categoryBits == 0x0010);
  CHECK(hull->GetFilterData().maskBits == 0x0001);
  for (int k = 0; k < 2; ++k) {
    const b2Fixture* leg = env.leg(k)->GetFixtureList();
    CHECK(leg->GetFilterData().categoryBits == 0x0020);
    CHECK(leg->GetFilterData().maskBits == 0x0001);
    const b2RevoluteJoint* joint = env.leg_joint(k);
    CHECK(joint->IsMotorEnabled());
    CHECK(joint->IsLimitEnabled());
    CHECK(joint->GetMaxMotorTorque() == doctest::Approx(40.0));
    CHECK(joint->GetReferenceAngle() == 0.0f);
    CHECK(joint->GetMotorSpeed() == doctest::Approx(k == 0 ? -0.3 : 0.3));
    CHECK(joint->GetLowerLimit() == doctest::Approx(k == 0 ? 0.4 : -0.9));
    CHECK(joint->GetUpperLimit() == doctest::Approx(k == 0 ? 0.9 : -0.4));
    // The hidden reset step snapped the legs (created at ±0.05 rad) into their limit ranges.
    CHECK(joint->GetJointAngle() == doctest::Approx(k == 0 ? 0.49 : -0.49).epsilon(0.05));
  }
  // legs[0] is the +x leg (Gymnasium's i = -1).
  CHECK(env.leg(0)->GetPosition().x > env.lander()->GetPosition().x);
  CHECK(env.leg(1)->GetPosition().x < env.lander()->GetPosition().x);
  // Ground: the y = 0 edge plus 10 terrain edges, all two-sided edges.
  int edges = 0;
  for (const b2Fixture* f = env.ground()->GetFixtureList(); f != nullptr; f = f->GetNext()) {
    CHECK(f->GetType() == b2Shape::e_edge);
    CHECK(static_cast<const b2EdgeShape*>(f->GetShape())->m_oneSided == false);
    ++edges;
  }
  CHECK(edges == 11);
}

TEST_CASE("lunar lander: config validation and gravity") {
  CHECK_THROWS_AS(Discrete(LunarLanderConfig{-12.0}), gcrl::Error);
  CHECK_THROWS_AS(Discrete(LunarLanderConfig{0.0}), gcrl::Error);
  CHECK_THROWS_AS(Discrete(LunarLanderConfig{std::nan("")}), gcrl::Error);
  CHECK_THROWS_AS(Discrete(LunarLanderConfig{-10.0, true, std::nan(""), 1.5}), gcrl::Error);
  Discrete low_gravity(LunarLanderConfig{-5.0});
  Rng rng(1);
  Obs before = low_gravity.reset(rng);
  for (int t = 0; t < 10; ++t) low_gravity.step(0);
  const double dv = (low_gravity.observation()[3] - before[3]) / vy_per_metre_per_second;
  CHECK(dv == doctest::Approx(-5.0 * 10 / 50.0).epsilon(0.02));
}

TEST_CASE("lunar lander: terrain with the flat helipad, and GCSL's flat terrain") {
  const double pad = 0.99 * Discrete::helipad_y;  // the smoothing puts the pad 1 % below helipad_y
  double lowest = 1e9, highest = -1e9;
  for (std::uint64_t seed = 0; seed < 50; ++seed) {
    Discrete env;
    Rng rng(seed);
    env.reset(rng);
    for (int i = 4; i <= 6; ++i) CHECK(env.terrain_y()[std::size_t(i)] == doctest::Approx(pad).epsilon(1e-12));
    CHECK(env.terrain_x()[4] == doctest::Approx(Discrete::helipad_x1));
    CHECK(env.terrain_x()[6] == doctest::Approx(Discrete::helipad_x2));
    CHECK(env.terrain_x()[10] == doctest::Approx(20.0));
    for (double y : env.terrain_y()) {
      lowest = std::min(lowest, y);
      highest = std::max(highest, y);
      CHECK(y >= 0.0);
      CHECK(y <= 0.99 * Discrete::world_height / 2);
    }
  }
  CHECK(lowest < 1.0);  // the hills are random
  CHECK(highest > 5.0);
  LunarLander<LanderActions::Discrete, LanderTerrain::Flat> flat;
  Rng rng(3);
  flat.reset(rng);
  for (double y : flat.terrain_y()) CHECK(y == doctest::Approx(pad).epsilon(1e-12));
}

TEST_CASE("lunar lander: with no-op it falls under gravity, a leg touches first, then it crashes") {
  Discrete env;
  Rng rng(3);
  const Obs start = env.reset(rng);
  CHECK(start[1] == doctest::Approx(1.41).epsilon(0.02));  // top of the screen
  Obs previous = start;
  int first_leg_contact = -1, crash = -1;
  for (int t = 0; t < 200 && crash < 0; ++t) {
    const auto result = env.step(0);
    const Obs& s = result.observation;
    if (first_leg_contact < 0 && (s[6] == 1.0 || s[7] == 1.0)) first_leg_contact = t;
    if (first_leg_contact < 0) {
      // In free flight vy drops by g / FPS = 0.2 m/s per step.
      CHECK((s[3] - previous[3]) / vy_per_metre_per_second == doctest::Approx(-0.2).epsilon(0.02));
      CHECK(s[1] < previous[1]);
      CHECK_FALSE(result.terminated);
    }
    if (result.terminated) {
      crash = t;
      CHECK(env.game_over());  // the lander's body touched the ground
      CHECK(result.reward == -100.0);
    }
    previous = s;
  }
  CHECK(first_leg_contact > 20);  // about 50 steps of fall
  CHECK(crash >= first_leg_contact);
}

TEST_CASE("lunar lander: the main engine decelerates the fall; side engines push and spin") {
  // Nominal main impulse 13 · 4/30 N·s per step on the whole lander: +17.5 m/s² against g = 10.
  const double expected_acceleration = 13.0 * (4.0 / 30.0) * 50.0 / total_mass - 10.0;
  double acceleration_sum = 0.0;
  constexpr int seeds = 40;
  for (std::uint64_t seed = 0; seed < seeds; ++seed) {
    Discrete env;
    Rng rng(seed);
    const Obs start = env.reset(rng);
    Obs s = start;
    for (int t = 0; t < 10; ++t) s = env.step(2).observation;
    CHECK(s[3] > start[3]);  // the fall slows down
    acceleration_sum += (s[3] - start[3]) / vy_per_metre_per_second / (10 / 50.0);
  }
  CHECK(expected_acceleration == doctest::Approx(7.48).epsilon(0.01));
  CHECK(acceleration_sum / seeds == doctest::Approx(expected_acceleration).epsilon(0.03));

  // Side engines against a no-op from the same state: action 1 pushes to -x and spins CCW.
  for (int action : {1, 3}) {
    Discrete with_engine, without;
    Rng rng_a(9), rng_b(9);
    with_engine.reset(rng_a);
    without.reset(rng_b);
    const Obs a = with_engine.step(action).observation;
    const Obs b = without.step(0).observation;
    const double sign = action == 1 ? 1.0 : -1.0;
    CHECK(sign * (a[5] - b[5]) > 0.0);  // angular velocity
    CHECK(sign * (a[2] - b[2]) < 0.0);  // horizontal velocity
  }
}

TEST_CASE("lunar lander: continuous throttles, dead zone and their equivalence with discrete actions") {
  using Throttle = Continuous::Throttle;
  auto throttle = [](double a0, double a1) { return Continuous::throttle_of(V2(a0, a1)); };
  CHECK(throttle(0.0, 0.0).main == 0.0);
  CHECK(throttle(-1.0, 0.0).main == 0.0);
  CHECK(throttle(1e-9, 0.0).main == doctest::Approx(0.5));
  CHECK(throttle(1.0, 0.0).main == 1.0);
  CHECK(throttle(7.0, 0.0).main == 1.0);  // clipped
  CHECK(throttle(0.0, 0.5).side_direction == 0);  // dead zone |a1| <= 0.5
  CHECK(throttle(0.0, -0.5).side_direction == 0);
  const Throttle right = throttle(0.0, 0.75);
  CHECK(right.side_direction == 1);
  CHECK(right.side == 0.75);
  const Throttle left = throttle(0.0, -3.0);
  CHECK(left.side_direction == -1);
  CHECK(left.side == 1.0);
  CHECK(Discrete::throttle_of(2).main == 1.0);
  CHECK(Discrete::throttle_of(1).side_direction == -1);
  CHECK(Discrete::throttle_of(3).side_direction == 1);
  CHECK(Discrete::throttle_of(0).main == 0.0);

  // Full continuous throttles drive exactly the discrete engines (same random stream).
  const std::vector<std::pair<int, V2>> pairs = {{0, V2(0, 0)}, {1, V2(0, -1)}, {2, V2(1, 0)}, {3, V2(0, 1)}};
  Discrete discrete;
  Continuous continuous;
  Rng rng_d(4), rng_c(4);
  CHECK(discrete.reset(rng_d) == continuous.reset(rng_c));
  Rng choice(5);
  for (int t = 0; t < 200; ++t) {
    const auto& [a, v] = pairs[choice.below(4)];
    const auto rd = discrete.step(a);
    const auto rc = continuous.step(v);
    REQUIRE(rd.observation == rc.observation);
    REQUIRE(rd.reward == rc.reward);
    if (rd.terminated) break;
  }
}

TEST_CASE("lunar lander: every step draws two dispersion values, whether an engine fires or not") {
  for (bool wind : {false, true}) {
    Discrete env(LunarLanderConfig{-10.0, wind});
    Rng rng(30);
    env.reset(rng);
    for (int action : {0, 1, 2, 3, 0}) {
      Rng expected = env.rng();
      expected();
      expected();
      env.step(action);
      CHECK(env.rng().state() == expected.state());
    }
  }
}

TEST_CASE("lunar lander: reward is the change of shaping minus fuel") {
  Continuous env;
  Rng rng(21), actions(22);
  Obs previous = env.reset(rng);
  int checked = 0;
  for (int t = 0; t < 300; ++t) {
    const V2 action(actions.uniform(-1.0, 1.0), actions.uniform(-1.0, 1.0));
    const auto result = env.step(action);
    if (result.terminated) break;
    const auto throttle = Continuous::throttle_of(action);
    const double expected = Continuous::shaping(result.observation) - Continuous::shaping(previous) -
                            0.30 * throttle.main - 0.03 * throttle.side;
    CHECK(result.reward == doctest::Approx(expected).epsilon(1e-12));
    previous = result.observation;
    ++checked;
  }
  CHECK(checked > 20);
  // The shaping itself: distance, speed, tilt and contacts.
  Obs s = Obs::Zero();
  CHECK(Continuous::shaping(s) == 0.0);
  s << 0.3, 0.4, 0.0, 0.0, -0.5, 0.0, 1.0, 1.0;
  CHECK(Continuous::shaping(s) == doctest::Approx(-50.0 - 50.0 + 20.0));
}

TEST_CASE("lunar lander: bounds and termination rules") {
  SUBCASE("leaving the screen sideways terminates with -100; no bound on y") {
    for (double x : {-0.5, 20.5}) {
      Discrete env;
      Rng rng(2);
      env.reset(rng);
      translate(env, x - env.lander()->GetPosition().x, 0.0);
      const auto result = env.step(0);
      CHECK(std::abs(result.observation[0]) >= 1.0);
      CHECK(result.terminated);
      CHECK(result.reward == -100.0);
      CHECK_FALSE(env.game_over());
    }
    Discrete env;
    Rng rng(2);
    env.reset(rng);
    translate(env, 8.5, 0.0);  // obs x about 0.85: still inside
    CHECK_FALSE(env.step(0).terminated);
    translate(env, -8.5, 25.0);  // far above the screen
    const auto high = env.step(0);
    CHECK(high.observation[1] > 3.0);
    CHECK_FALSE(high.terminated);
  }
  SUBCASE("coming to rest terminates with +100, and wins over an earlier crash") {
    Discrete env;
    Rng rng(3);
    env.reset(rng);
    gcrl::env::StepResult<Obs> result;
    bool crashed = false;
    int t = 0;
    for (; t < 1000; ++t) {
      result = env.step(0);
      if (!crashed && result.terminated) {
        CHECK(result.reward == -100.0);
        crashed = env.game_over();
      }
      if (!env.lander()->IsAwake()) break;
    }
    CHECK(crashed);
    CHECK(t < 1000);
    CHECK(env.game_over());  // the crash flag stays set
    CHECK(result.terminated);
    CHECK(result.reward == 100.0);
  }
  SUBCASE("a soft landing comes to rest on both legs") {
    Continuous env;
    const Episode episode = heuristic_episode(env, 0);
    CHECK(episode.last.terminated);
    CHECK(episode.last.reward == 100.0);
    CHECK_FALSE(episode.game_over);
    CHECK_FALSE(env.lander()->IsAwake());
    CHECK(episode.last.observation[6] == 1.0);
    CHECK(episode.last.observation[7] == 1.0);
    CHECK(std::abs(episode.last.observation[0]) < 0.2);  // on the pad
    CHECK(std::abs(episode.last.observation[1]) < 0.05);  // resting height is pad + leg length
  }
  SUBCASE("the registered time limit truncates at 1000 steps") {
    // The heuristic, told it is 1 lower than it is, hovers near y = 1 and never lands.
    Continuous env;
    Rng rng(5);
    Obs observation = env.reset(rng);
    int t = 0;
    gcrl::env::StepResult<Obs> result;
    do {
      Obs believed = observation;
      believed[1] -= 1.0;
      result = env.step(gcrl::env::lander_heuristic_continuous(believed));
      observation = result.observation;
      ++t;
      if (t < 1000) REQUIRE_FALSE(result.truncated);
    } while (!result.terminated && !result.truncated);
    CHECK(t == 1000);
    CHECK(result.truncated);
    CHECK_FALSE(result.terminated);
    CHECK(env.elapsed_steps() == 1000);
    env.reset(rng);
    CHECK(env.elapsed_steps() == 0);
  }
}

TEST_CASE("lunar lander: the heuristic controller scores above 200 over 100 seeds") {
  // Gymnasium (Box2D 2.3): continuous 284 ± 19, discrete 237 ± 106 per episode.
  constexpr int seeds = 100;
  Continuous continuous;
  Discrete discrete;
  double continuous_sum = 0.0, discrete_sum = 0.0;
  int continuous_rests = 0;
  for (std::uint64_t seed = 0; seed < seeds; ++seed) {
    const Episode c = heuristic_episode(continuous, seed);
    continuous_sum += c.total_reward;
    continuous_rests += c.last.terminated && c.last.reward == 100.0;
    discrete_sum += heuristic_episode(discrete, seed).total_reward;
  }
  const double continuous_mean = continuous_sum / seeds;
  const double discrete_mean = discrete_sum / seeds;
  INFO("continuous mean " << continuous_mean << ", discrete mean " << discrete_mean);
  CHECK(continuous_mean >= 200.0);
  CHECK(continuous_mean == doctest::Approx(284.0).epsilon(0.05));
  CHECK(discrete_mean >= 200.0);
  CHECK(continuous_rests >= 95);
}

TEST_CASE("lunar lander: the same seed gives the same trajectory") {
  Discrete a, b, c;
  const auto first = random_rollout(a, 42, 400);
  CHECK(first == random_rollout(b, 42, 400));  // bit for bit, across instances
  CHECK(first == random_rollout(a, 42, 400));  // and after a reset of the same instance
  CHECK(first != random_rollout(c, 43, 400));
  Continuous d, e;
  CHECK(random_rollout(d, 7, 300) == random_rollout(e, 7, 300));
  // Wind changes the trajectory (and stays deterministic).
  Discrete windy(LunarLanderConfig{-10.0, true}), windy_again(LunarLanderConfig{-10.0, true});
  const auto blown = random_rollout(windy, 42, 400);
  CHECK(blown != first);
  CHECK(blown == random_rollout(windy_again, 42, 400));
}

TEST_CASE("lunar lander: a moved environment continues the same trajectory") {
  Discrete original, reference;
  Rng rng_a(8), rng_b(8);
  original.reset(rng_a);
  reference.reset(rng_b);
  for (int t = 0; t < 20; ++t) {
    original.step(t % 4);
    reference.step(t % 4);
  }
  Discrete moved(std::move(original));
  for (int t = 0; t < 60; ++t) REQUIRE(moved.step(t % 3).observation == reference.step(t % 3).observation);
}

TEST_CASE("lunar goal: concepts, name, flat terrain and the start distribution") {
  static_assert(gcrl::env::DiscreteGoalEnv<LunarGoal>);
  static_assert(LunarGoal::obs_dim == 8 && LunarGoal::goal_dim == 5 && LunarGoal::num_actions == 4);
  static_assert(LunarGoal::frame_skip == 2 && LunarGoal::max_episode_steps == 50);
  LunarGoal env;
  CHECK(std::string(env.name()) == "lunar");
  Rng rng(1);
  constexpr int resets = 1000;
  // The ±1000 N push acts for one step of 1/50 s on about 4.96 kg: at most 4.03 m/s per axis.
  const double max_push_speed = 1000.0 / 50.0 / total_mass;
  double vx_low = 1e9, vx_high = -1e9, vx_sum = 0.0;
  for (int i = 0; i < resets; ++i) {
    const Obs s = env.reset(rng);
    for (double y : env.inner().terrain_y()) CHECK(y == doctest::Approx(0.99 * LunarGoal::Inner::helipad_y));
    CHECK(std::abs(s[0]) < max_push_speed / 50.0 / 10.0 + 1e-3);  // top centre, moved one step
    CHECK(s[1] == doctest::Approx(1.41).epsilon(0.015));
    CHECK(std::abs(s[2]) < 0.2 * max_push_speed + 0.01);
    CHECK(std::abs(s[4]) < 0.01);
    CHECK(s[6] == 0.0);
    CHECK(s[7] == 0.0);
    vx_low = std::min(vx_low, s[2]);
    vx_high = std::max(vx_high, s[2]);
    vx_sum += s[2];
  }
  // Uniform push: the whole range is covered, centred on 0 (standard deviation 0.47 / sqrt(1000)).
  CHECK(vx_low < -0.7);
  CHECK(vx_high > 0.7);
  CHECK(std::abs(vx_sum / resets) < 0.06);
}

TEST_CASE("lunar goal: goals are at ground level, half landed upright, half airborne") {
  LunarGoal env;
  Rng rng(17);
  constexpr int draws = 20000;
  int landed = 0;
  double x_sum = 0.0, x_square = 0.0, angle_square = 0.0;
  for (int i = 0; i < draws; ++i) {
    const LunarGoal::Goal goal = env.sample_goal(rng);
    CHECK(goal[1] == 0.0);
    REQUIRE(goal[3] == goal[4]);
    REQUIRE((goal[3] == 0.0 || goal[3] == 1.0));
    x_sum += goal[0];
    x_square += goal[0] * goal[0];
    if (goal[3] == 1.0) {
      ++landed;
      CHECK(goal[2] == 0.0);
    } else {
      angle_square += goal[2] * goal[2];
    }
  }
  const double landed_share = double(landed) / draws;
  CHECK(landed_share == doctest::Approx(0.5).epsilon(0.04));  // 5 standard errors
  CHECK(std::abs(x_sum / draws) < 0.011);  // 5 standard errors
  CHECK(std::sqrt(x_square / draws) == doctest::Approx(0.3).epsilon(0.03));
  CHECK(std::sqrt(angle_square / (draws - landed)) == doctest::Approx(0.2).epsilon(0.04));
}

TEST_CASE("lunar goal: each action is repeated twice, 50 steps then truncated, never terminated") {
  LunarGoal env;
  LunarGoal::Inner twin;
  Rng rng_a(6), rng_b(6), actions(7);
  CHECK(env.reset(rng_a) == twin.reset(rng_b));
  for (int t = 1; t <= LunarGoal::max_episode_steps; ++t) {
    const int action = static_cast<int>(actions.below(4));
    const auto result = env.step(action);
    twin.step(action);
    const Obs expected = twin.step(action).observation;
    REQUIRE(result.observation == expected);
    CHECK(result.reward == 0.0);
    CHECK_FALSE(result.terminated);
    CHECK(result.truncated == (t == LunarGoal::max_episode_steps));
  }
  CHECK(env.elapsed_steps() == 50);
  CHECK(env.inner().elapsed_steps() == 100);
  // A no-op episode crashes within the horizon (2 s of fall), and the episode goes on regardless.
  Rng rng(3);
  env.reset(rng);
  CHECK(env.elapsed_steps() == 0);
  bool crashed_at_some_step = false;
  for (int t = 0; t < LunarGoal::max_episode_steps; ++t) {
    const auto result = env.step(0);
    CHECK_FALSE(result.terminated);
    if (env.inner().game_over() && !crashed_at_some_step) {
      crashed_at_some_step = true;
      CHECK(t < LunarGoal::max_episode_steps - 1);
    }
  }
  CHECK(crashed_at_some_step);
}

TEST_CASE("lunar goal: achieved goal and the (x, y) success metric") {
  Obs s;
  s << 0.1, -0.2, 0.3, 0.4, 0.5, 0.6, 1.0, 0.0;
  const LunarGoal::Goal achieved = LunarGoal::achieved_goal(s);
  CHECK(achieved == LunarGoal::Goal(0.1, -0.2, 0.5, 1.0, 0.0));
  CHECK(LunarGoal::success_threshold == 0.08);
  // Only x and y count: angle and contacts may differ freely.
  CHECK(LunarGoal::goal_distance(achieved, LunarGoal::Goal(0.1, -0.2, -1.0, 0.0, 1.0)) == 0.0);
  CHECK(LunarGoal::goal_distance(achieved, LunarGoal::Goal(0.13, -0.16, 0.5, 1.0, 0.0)) == doctest::Approx(0.05));
  CHECK_FALSE(LunarGoal::landed(s));
  s[7] = 1.0;
  CHECK(LunarGoal::landed(s));
  // A no-op lander falls to the ground within the horizon (about 1.4 s of 2): goal y = 0 is
  // ground level, so a goal at its final x succeeds, and one 0.1 further in x does not.
  LunarGoal env;
  Rng rng(12);
  for (int e = 0; e < 40; ++e) {
    Obs observation = env.reset(rng);
    for (int t = 0; t < LunarGoal::max_episode_steps; ++t) observation = env.step(0).observation;
    const LunarGoal::Goal reached = LunarGoal::achieved_goal(observation);
    CHECK(std::abs(observation[1]) < 0.05);
    CHECK(LunarGoal::goal_distance(reached, LunarGoal::Goal(observation[0], 0.0, 0.0, 1.0, 1.0)) <
          LunarGoal::success_threshold);
    CHECK(LunarGoal::goal_distance(reached, LunarGoal::Goal(observation[0] + 0.1, 0.0, 0.0, 1.0, 1.0)) >
          LunarGoal::success_threshold);
  }
}

TEST_CASE("lunar goal: the same seed gives the same trajectory") {
  // GCSL's loop: sample a goal, reset, 50 steps.
  auto rollout = [](std::uint64_t seed) {
    LunarGoal env;
    Rng rng(seed);
    std::vector<double> trace;
    for (int episode = 0; episode < 5; ++episode) {
      const auto goal = env.sample_goal(rng);
      const auto start = env.reset(rng);
      trace.insert(trace.end(), goal.begin(), goal.end());
      trace.insert(trace.end(), start.begin(), start.end());
      for (int t = 0; t < LunarGoal::max_episode_steps; ++t) {
        const auto s = env.step(static_cast<int>(rng.below(4))).observation;
        trace.insert(trace.end(), s.begin(), s.end());
      }
    }
    return trace;
  };
  CHECK(rollout(5) == rollout(5));
  CHECK(rollout(5) != rollout(6));
}
