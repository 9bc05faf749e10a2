// Bounds, physics facts (the hook opens and closes the door), goals and determinism of the
// door task.
#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/door.hpp"
#include "gcrl/env/goal_env.hpp"

namespace {

using gcrl::Rng;
using gcrl::env::Discretized;
using gcrl::env::Door;
using V1 = gcrl::Vec<double, 1>;
using V3 = gcrl::Vec<double, 3>;
using V4 = gcrl::Vec<double, 4>;

// The door swinging into a hook held at the edge of the hand box can press the hand into its
// (soft) joint limit by about a millimetre; the hinge stop likewise yields a few milliradians.
constexpr double hand_edge_tolerance = 2e-3;
constexpr double hinge_stop_tolerance = 5e-3;
constexpr double tracking_tolerance = 1e-5;

V3 hand_of(const V4& observation) { return observation.head<3>(); }

void place(Door& env, V3 hand, double angle = 0.0) {
  Door::PhysicsState state;
  state.qpos << hand, angle;
  env.set_state(state);
}

bool mujoco_warned(const Door& env) {
  for (int i = 0; i < mjNWARNING; ++i) {
    if (env.data()->warning[i].number != 0) return true;
  }
  return false;
}

V3 commanded_motion(const V3& hand, const V3& action) {
  V3 motion;
  for (int k = 0; k < 3; ++k) {
    const double end = std::clamp(hand[k] + Door::action_scale * std::clamp(action[k], -1.0, 1.0),
                                  Door::hand_low[k], Door::hand_high[k]);
    motion[k] = end - hand[k];
  }
  return motion;
}

bool inside(const V3& hand, double tolerance) {
  for (int k = 0; k < 3; ++k) {
    if (hand[k] < Door::hand_low[k] - tolerance || hand[k] > Door::hand_high[k] + tolerance) return false;
  }
  return true;
}

// From the reset pose: lower the hook behind the handle bar, then pull straight back (-y).
// Returns the largest door angle seen.
double scripted_pull(Door& env, int pull_steps) {
  for (int t = 0; t < 3; ++t) env.step(V3(0.0, 0.0, -1.0));
  double widest = env.door_angle();
  for (int t = 0; t < pull_steps; ++t) widest = std::max(widest, env.step(V3(0.0, -1.0, 0.0)).observation[3]);
  return widest;
}

std::vector<V4> random_rollout(Door& env, Rng& rng, int episodes, int horizon) {
  std::vector<V4> trajectory;
  for (int e = 0; e < episodes; ++e) {
    trajectory.push_back(V4::Constant(env.sample_goal(rng)[0]));
    trajectory.push_back(env.reset(rng));
    for (int t = 0; t < horizon; ++t) {
      const V3 action(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
      trajectory.push_back(env.step(action).observation);
    }
  }
  return trajectory;
}

}  // namespace

TEST_CASE("door: concepts, name, shared model and discrete actions") {
  static_assert(gcrl::env::GoalEnv<Door>);
  static_assert(gcrl::env::ContinuousActions<Door>);
  static_assert(Door::obs_dim == 4 && Door::goal_dim == 1 && Door::action_dim == 3);
  using DiscreteDoor = Discretized<Door, 3>;
  static_assert(gcrl::env::DiscreteGoalEnv<DiscreteDoor>);
  static_assert(DiscreteDoor::num_actions == 27);
  CHECK(std::string(Door().name()) == "door");
  CHECK(std::string(DiscreteDoor().name()) == "door");
  Door a, b;
  CHECK(a.model() == b.model());
  CHECK(a.data() != b.data());
  const mjModel* m = a.model();
  CHECK(m->nmocap == 1);
  CHECK(m->eq_type[0] == mjEQ_WELD);
  const int hinge = mj_name2id(m, mjOBJ_JOINT, "door_hinge");
  CHECK(m->jnt_type[hinge] == mjJNT_HINGE);
  CHECK(m->jnt_range[2 * hinge] == 0.0);
  CHECK(m->jnt_range[2 * hinge + 1] == Door::max_door_angle);
  CHECK(m->jnt_pos[3 * hinge] == 0.0);  // the axis passes through the door body's origin,
  const int door = mj_name2id(m, mjOBJ_BODY, "door");
  CHECK(m->body_pos[3 * door] == Door::hinge_position[0]);  // which stands at the hinge
  CHECK(m->body_pos[3 * door + 1] == Door::hinge_position[1]);
  for (int k = 0; k < 3; ++k) {
    const int joint = m->body_jntadr[mj_name2id(m, mjOBJ_BODY, "hand")] + k;
    CHECK(m->jnt_range[2 * joint] == Door::hand_low[k]);
    CHECK(m->jnt_range[2 * joint + 1] == Door::hand_high[k]);
  }
}

TEST_CASE("door: reset puts the hand at the reference's start, the door shut, at rest") {
  Door env;
  Rng rng(3);
  const Rng::State before = rng.state();
  for (int i = 0; i < 3; ++i) {
    env.step(V3(1.0, -1.0, -1.0));
    const V4 start = env.reset(rng);
    CHECK(start == V4(-0.05, 0.635, 0.225, 0.0));
    CHECK(env.state().qvel.isZero());
  }
  CHECK(rng.state() == before);  // the start is fixed: reset draws nothing
  // The hook hangs clear above the bar and in front of the door: nothing touches.
  CHECK(env.data()->ncon == 0);
}

TEST_CASE("door: goals are uniform door angles in [0, 0.83]") {
  Door env;
  Rng rng(11);
  constexpr int draws = 20000;
  constexpr int bins = 10;
  std::array<int, bins> counts{};
  double sum = 0.0, sum_squares = 0.0, low = 1.0, high = 0.0;
  bool in_range = true;
  for (int i = 0; i < draws; ++i) {
    const double goal = env.sample_goal(rng)[0];
    in_range = in_range && goal >= 0.0 && goal <= Door::max_door_angle;
    sum += goal;
    sum_squares += goal * goal;
    low = std::min(low, goal);
    high = std::max(high, goal);
    ++counts[std::min(bins - 1, static_cast<int>(goal / Door::max_door_angle * bins))];
  }
  CHECK(in_range);
  CHECK(low < 0.001);
  CHECK(high > 0.829);
  const double mean = sum / draws;
  const double variance = sum_squares / draws - mean * mean;
  CHECK(mean == doctest::Approx(0.415).epsilon(0.02));  // std of the mean 0.0017
  CHECK(variance == doctest::Approx(0.83 * 0.83 / 12).epsilon(0.03));
  double chi_square = 0.0;
  for (int count : counts) chi_square += (count - draws / bins) * (count - draws / bins) / double(draws / bins);
  INFO("door goal chi-square " << chi_square << " (df 9)");
  CHECK(chi_square < 33.7);  // p = 1e-4 for 9 degrees of freedom
}

TEST_CASE("door: goal helpers and the success metric on the angle") {
  CHECK(Door::success_threshold == 0.05);
  const V4 observation(0.0, 0.5, 0.2, 0.4);
  CHECK(Door::achieved_goal(observation) == V1::Constant(0.4));
  CHECK(Door::goal_distance(V1::Constant(0.4), V1::Constant(0.43)) == doctest::Approx(0.03));
  CHECK(Door::goal_distance(V1::Constant(0.7), V1::Constant(0.6)) == doctest::Approx(0.1));
  Door env;
  Rng rng(0);
  env.reset(rng);
  const auto result = env.step(V3(0.0, -1.0, 0.0));
  CHECK(result.reward == 0.0);
  CHECK_FALSE(result.terminated);
  CHECK_FALSE(result.truncated);
}

TEST_CASE("door: a scripted pull with the hook opens the door past 0.5 rad, to its stop") {
  Door env;
  Rng rng(0);
  env.reset(rng);
  // Pulling back without lowering the hook passes over the handle: the door stays shut.
  for (int t = 0; t < 10; ++t) env.step(V3(0.0, -1.0, 0.0));
  CHECK(env.door_angle() == 0.0);
  // Lowered behind the bar, the hook drags the door open. Engaged anywhere along the bar.
  for (double x : {-0.1, -0.05, 0.0, 0.05}) {
    env.reset(rng);
    place(env, V3(x, Door::hand_reset[1], Door::hand_reset[2]));
    const double widest = scripted_pull(env, 10);
    CAPTURE(x);
    CHECK(widest > 0.5);
    CHECK(widest > 0.6);
    CHECK(widest < Door::max_door_angle + hinge_stop_tolerance);
  }
  // Pulling on opens it to the stop at 0.83 rad.
  env.reset(rng);
  const double widest = scripted_pull(env, 20);
  INFO("widest scripted opening " << widest);
  CHECK(widest == doctest::Approx(Door::max_door_angle).epsilon(0.005));
  CHECK(inside(hand_of(env.observation()), hand_edge_tolerance));
}

TEST_CASE("door: the door holds the angle where the hook leaves it; the hook pushes it shut") {
  Door env;
  Rng rng(0);
  env.reset(rng);
  for (int t = 0; t < 3; ++t) env.step(V3(0.0, 0.0, -1.0));
  double angle = env.door_angle();
  while (angle < 0.45) angle = env.step(V3(0.0, -1.0, 0.0)).observation[3];
  for (int t = 0; t < 2; ++t) env.step(V3::Zero());  // the door coasts a little, then stops
  const double held = env.door_angle();
  CHECK(held - angle < 0.05);
  for (int t = 0; t < 10; ++t) env.step(V3::Zero());
  CHECK(env.door_angle() == doctest::Approx(held).epsilon(1e-4));
  CHECK(Door::goal_distance(Door::achieved_goal(env.observation()), V1::Constant(0.47)) <
        Door::success_threshold);
  // Pushing forward again closes it (the hook bears on the door face).
  for (int t = 0; t < 15; ++t) env.step(V3(0.0, 1.0, 0.0));
  CHECK(env.door_angle() < 0.01);
  CHECK(env.door_angle() > -hinge_stop_tolerance);
}

TEST_CASE("door: the hand stays in its box and the door in its range under random actions") {
  Discretized<Door, 3> discrete;
  Door& env = discrete.inner();
  Rng rng(1);
  bool inside_always = true, angle_in_range = true, motion_bounded = true, finite = true;
  double widest = 0.0, largest_excess = -1.0, largest_violation = 0.0;
  for (int episode = 0; episode < 24; ++episode) {
    V4 previous = env.reset(rng);
    for (int t = 0; t < 50; ++t) {
      V3 action;
      V4 next;
      if (episode % 2 == 0) {  // GCSL's 27 discrete actions
        const int a = static_cast<int>(rng.below(Discretized<Door, 3>::num_actions));
        action = Discretized<Door, 3>::continuous_action(a);
        next = discrete.step(a).observation;
      } else {
        action = V3(rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2));
        next = env.step(action).observation;
      }
      finite = finite && next.allFinite();
      inside_always = inside_always && inside(hand_of(next), hand_edge_tolerance);
      for (int k = 0; k < 3; ++k) {
        largest_violation = std::max({largest_violation, Door::hand_low[k] - next[k], next[k] - Door::hand_high[k]});
      }
      angle_in_range = angle_in_range && next[3] > -hinge_stop_tolerance &&
                       next[3] < Door::max_door_angle + hinge_stop_tolerance;
      // Contact may deflect the hook (up over the bar, along the door), not send it farther.
      const double excess =
          (hand_of(next) - hand_of(previous)).norm() - commanded_motion(hand_of(previous), action).norm();
      largest_excess = std::max(largest_excess, excess);
      motion_bounded = motion_bounded && excess < 2e-3;
      widest = std::max(widest, next[3]);
      previous = next;
    }
  }
  INFO("largest excess of hand motion over the command " << largest_excess << ", largest box violation "
                                                           << largest_violation);
  CHECK(finite);
  CHECK(inside_always);
  CHECK(angle_in_range);
  CHECK(motion_bounded);
  CHECK_FALSE(mujoco_warned(env));
  CHECK(widest > 0.1);  // random play does open the door, so the contacts are exercised
}

TEST_CASE("door: the hand moves at most 0.02 per axis and step, the full 0.02 when free") {
  Door env;
  Rng rng(5);
  env.reset(rng);
  // Free space with the door shut: above the bar (hook tip above 0.13) and clear of the door.
  double largest = 0.0;
  for (int t = 0; t < 200; ++t) {
    const V3 hand = hand_of(env.observation());
    V3 action(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5));
    if (hand.y() > 0.62) action.y() = -1.0;
    if (hand.z() < 0.245) action.z() = 1.0;
    const V4 next = env.step(action).observation;
    largest = std::max(largest, (hand_of(next) - hand).cwiseAbs().maxCoeff());
    CHECK(next[3] == 0.0);
  }
  CHECK(largest <= Door::action_scale + tracking_tolerance);
  CHECK(largest > Door::action_scale - 0.001);
  // Straight full-speed steps cover 0.02 on every axis.
  place(env, V3(-0.09, 0.46, 0.11));
  for (int t = 0; t < 5; ++t) {  // the hook ends 0.02 in front of the bar
    const V3 hand = hand_of(env.observation());
    const V3 moved = hand_of(env.step(V3(1.0, 1.0, 1.0)).observation) - hand;
    CAPTURE(t);
    for (int k = 0; k < 3; ++k) {
      CHECK(moved[k] <= Door::action_scale + tracking_tolerance);
      CHECK(moved[k] > (t == 0 ? 0.019 : 0.0199));
    }
  }
}

TEST_CASE("door: the same seed gives the same trajectory") {
  Door a, b, c;
  Rng rng_a(42), rng_b(42), rng_c(43);
  const auto first = random_rollout(a, rng_a, 6, 50);
  CHECK(first == random_rollout(b, rng_b, 6, 50));  // bit for bit
  CHECK(first != random_rollout(c, rng_c, 6, 50));
}

TEST_CASE("door: state() / set_state() and copies resume bit for bit") {
  Door env;
  Rng rng(5);
  env.reset(rng);
  scripted_pull(env, 4);  // mid-swing, hook on the bar: contacts are live
  const auto checkpoint = env.state();
  CHECK_FALSE(checkpoint.qvel.isZero());
  CHECK(checkpoint.qpos[3] > 0.2);
  Door copy = env;
  std::vector<V3> actions;
  for (int t = 0; t < 20; ++t) {
    actions.emplace_back(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
  }
  std::vector<V4> original, resumed, copied;
  for (const V3& a : actions) original.push_back(env.step(a).observation);
  for (const V3& a : actions) copied.push_back(copy.step(a).observation);
  env.set_state(checkpoint);
  CHECK(env.state() == checkpoint);
  for (const V3& a : actions) resumed.push_back(env.step(a).observation);
  CHECK(original == resumed);
  CHECK(original == copied);
}
