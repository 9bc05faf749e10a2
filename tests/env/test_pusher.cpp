// Bounds, physics facts, start and goal distributions and determinism of the pusher task.
#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/pusher.hpp"

namespace {

using gcrl::Rng;
using gcrl::env::Discretized;
using gcrl::env::Pusher;
using V2 = gcrl::Vec<double, 2>;
using V4 = gcrl::Vec<double, 4>;

// A hand pressed against the edge, or driven into its joint limit by the puck, may pass it by
// this much (soft constraints); the puck's limits sit 2 mm inside the box, so it never does.
constexpr double hand_edge_tolerance = 1e-4;
// Discretisation error of the weld's tracking (the hand overshoots a straight-line path by
// about a micrometre at most).
constexpr double tracking_tolerance = 1e-5;

V2 hand_of(const V4& observation) { return observation.head<2>(); }
V2 puck_of(const V4& observation) { return observation.tail<2>(); }

void place(Pusher& env, V2 hand, V2 puck) {
  Pusher::PhysicsState state;
  state.qpos << hand, puck;
  env.set_state(state);
}

bool mujoco_warned(const Pusher& env) {
  for (int i = 0; i < mjNWARNING; ++i) {
    if (env.data()->warning[i].number != 0) return true;
  }
  return false;
}

// Where the hand would go with no obstacle: start + 0.02 * clamp(action), clipped to the box.
V2 commanded_motion(const V2& hand, const V2& action) {
  V2 motion;
  for (int k = 0; k < 2; ++k) {
    const double end = std::clamp(hand[k] + Pusher::action_scale * std::clamp(action[k], -1.0, 1.0),
                                  Pusher::workspace_low[k], Pusher::workspace_high[k]);
    motion[k] = end - hand[k];
  }
  return motion;
}

bool inside(const V2& point, double tolerance) {
  for (int k = 0; k < 2; ++k) {
    if (point[k] < Pusher::workspace_low[k] - tolerance || point[k] > Pusher::workspace_high[k] + tolerance) {
      return false;
    }
  }
  return true;
}

// Pushes the puck to `target`: get behind it (on the far side from the target), then push
// along the line to the target, slowing down on arrival and stopping within 0.015 of it
// (going back round the puck to correct a small overshoot is not this script's business).
void push_puck_to(Pusher& env, V2 target, int steps) {
  for (int t = 0; t < steps; ++t) {
    const V4 observation = env.observation();
    const V2 hand = hand_of(observation), puck = puck_of(observation);
    const V2 to_target = target - puck;
    V2 aim = hand;
    if (to_target.norm() > 0.015) {
      const V2 direction = to_target.normalized();
      const V2 behind = puck - (Pusher::min_hand_puck_distance + 0.005) * direction;
      aim = (hand - behind).norm() > 0.01 ? behind : V2(hand + std::min(0.02, to_target.norm()) * direction);
    }
    env.step(((aim - hand) / Pusher::action_scale).cwiseMax(-1.0).cwiseMin(1.0));
  }
}

std::vector<V4> random_rollout(Pusher& env, Rng& rng, int episodes, int horizon) {
  std::vector<V4> trajectory;
  for (int e = 0; e < episodes; ++e) {
    trajectory.push_back(env.sample_goal(rng));
    trajectory.push_back(env.reset(rng));
    for (int t = 0; t < horizon; ++t) {
      const V2 action(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
      trajectory.push_back(env.step(action).observation);
    }
  }
  return trajectory;
}

}  // namespace

TEST_CASE("pusher: concepts, name, shared model and discrete actions") {
  static_assert(gcrl::env::GoalEnv<Pusher>);
  static_assert(gcrl::env::ContinuousActions<Pusher>);
  static_assert(Pusher::obs_dim == 4 && Pusher::goal_dim == 4 && Pusher::action_dim == 2);
  using DiscretePusher = Discretized<Pusher, 3>;
  static_assert(gcrl::env::DiscreteGoalEnv<DiscretePusher>);
  static_assert(DiscretePusher::num_actions == 9);
  CHECK(std::string(Pusher().name()) == "pusher");
  CHECK(std::string(DiscretePusher().name()) == "pusher");
  Pusher a, b;
  CHECK(a.model() == b.model());  // one mjModel per environment type
  CHECK(a.data() != b.data());    // one mjData per instance
  const mjModel* m = a.model();
  CHECK(m->nmocap == 1);
  CHECK(m->neq == 1);
  CHECK(m->eq_type[0] == mjEQ_WELD);
  CHECK(m->opt.timestep == doctest::Approx(0.0025));
  const int hand_x = mj_name2id(m, mjOBJ_JOINT, "hand_x");
  const int puck_y = mj_name2id(m, mjOBJ_JOINT, "puck_y");
  CHECK(m->jnt_range[2 * hand_x] == Pusher::workspace_low[0]);
  CHECK(m->jnt_range[2 * hand_x + 1] == Pusher::workspace_high[0]);
  CHECK(m->jnt_range[2 * puck_y] > Pusher::workspace_low[1]);  // the puck's limits lie inside
  CHECK(m->jnt_range[2 * puck_y + 1] < Pusher::workspace_high[1]);
  const int puck = mj_name2id(m, mjOBJ_GEOM, "puck");
  const int end_effector = mj_name2id(m, mjOBJ_GEOM, "end_effector");
  CHECK(m->geom_size[3 * puck] == doctest::Approx(Pusher::puck_radius));
  CHECK(m->geom_size[3 * end_effector] == doctest::Approx(Pusher::end_effector_radius));
  Rng rng(0);
  a.reset(rng);
  CHECK(a.data()->xpos[3 * mj_name2id(m, mjOBJ_BODY, "hand") + 2] == doctest::Approx(Pusher::hand_z));
  CHECK(a.data()->xpos[3 * mj_name2id(m, mjOBJ_BODY, "puck") + 2] == doctest::Approx(Pusher::puck_z));
}

TEST_CASE("pusher: starts follow the reference's boxes and overlap rule") {
  Pusher env;
  Rng rng(7);
  constexpr int draws = 4000;
  V2 hand_sum = V2::Zero(), puck_sum = V2::Zero();
  V2 hand_min = V2::Constant(1.0), hand_max = V2::Constant(-1.0);
  V2 puck_min = V2::Constant(1.0), puck_max = V2::Constant(-1.0);
  bool all_valid = true;
  for (int i = 0; i < draws; ++i) {
    const V4 start = env.reset(rng);
    const V2 hand = hand_of(start), puck = puck_of(start);
    for (int k = 0; k < 2; ++k) {
      all_valid = all_valid && hand[k] >= Pusher::hand_start_low[k] && hand[k] <= Pusher::hand_start_high[k];
      all_valid = all_valid && puck[k] >= Pusher::puck_start_low[k] && puck[k] <= Pusher::puck_start_high[k];
    }
    all_valid = all_valid && (hand - puck).norm() > Pusher::min_hand_puck_distance;
    all_valid = all_valid && env.state().qvel.isZero();
    hand_sum += hand;
    puck_sum += puck;
    hand_min = hand_min.cwiseMin(hand);
    hand_max = hand_max.cwiseMax(hand);
    puck_min = puck_min.cwiseMin(puck);
    puck_max = puck_max.cwiseMax(puck);
  }
  CHECK(all_valid);
  for (int k = 0; k < 2; ++k) {  // the boxes are covered to their edges
    CHECK(hand_min[k] < Pusher::hand_start_low[k] + 0.001);
    CHECK(hand_max[k] > Pusher::hand_start_high[k] - 0.001);
    CHECK(puck_max[k] > Pusher::puck_start_high[k] - 0.002);
  }
  // The hand is never redrawn, so it is uniform: its mean is the box centre (std of the mean
  // 0.0087 / sqrt(4000) = 1.4e-4).
  const V2 hand_mean = hand_sum / draws;
  CHECK(std::abs(hand_mean.x() - (-0.185)) < 7e-4);
  CHECK(std::abs(hand_mean.y() - 0.515) < 7e-4);
  // The puck is uniform given the hand, outside the hand's 0.055 disc: its mean, integrated
  // numerically over both boxes (midpoint rule), sits up and right of the box centre.
  V2 expected = V2::Zero();
  constexpr int hand_cells = 12, puck_cells = 80;
  for (int i = 0; i < hand_cells; ++i) {
    for (int j = 0; j < hand_cells; ++j) {
      const V2 hand(-0.20 + 0.03 * (i + 0.5) / hand_cells, 0.50 + 0.03 * (j + 0.5) / hand_cells);
      V2 sum = V2::Zero();
      int count = 0;
      for (int p = 0; p < puck_cells; ++p) {
        for (int q = 0; q < puck_cells; ++q) {
          const V2 puck(-0.17 + 0.07 * (p + 0.5) / puck_cells, 0.53 + 0.07 * (q + 0.5) / puck_cells);
          if ((puck - hand).norm() > Pusher::min_hand_puck_distance) {
            sum += puck;
            ++count;
          }
        }
      }
      expected += sum / count;
    }
  }
  expected /= hand_cells * hand_cells;
  const V2 puck_mean = puck_sum / draws;
  INFO("puck start mean " << puck_mean.transpose() << ", expected " << expected.transpose());
  CHECK(expected.x() > -0.135);
  CHECK(expected.y() > 0.565);
  CHECK(std::abs(puck_mean.x() - expected.x()) < 1.5e-3);  // std of the mean about 3e-4
  CHECK(std::abs(puck_mean.y() - expected.y()) < 1.5e-3);
}

TEST_CASE("pusher: goals are uniform over the workspace, hand and puck apart") {
  Pusher env;
  Rng rng(11);
  constexpr int draws = 20000;
  V4 sum = V4::Zero();
  V4 low = V4::Constant(1.0), high = V4::Constant(-1.0);
  bool all_valid = true;
  for (int i = 0; i < draws; ++i) {
    const V4 goal = env.sample_goal(rng);
    all_valid = all_valid && inside(hand_of(goal), 0.0) && inside(puck_of(goal), 0.0);
    all_valid = all_valid && (hand_of(goal) - puck_of(goal)).norm() > Pusher::min_hand_puck_distance;
    sum += goal;
    low = low.cwiseMin(goal);
    high = high.cwiseMax(goal);
  }
  CHECK(all_valid);
  const V4 mean = sum / draws;
  const V4 centre(0.0, 0.6, 0.0, 0.6);
  // Uniform over a 0.4 x 0.2 box, with a rejection that is symmetric about the centre: std of
  // the mean 0.115 / sqrt(20000) = 8e-4 in x, 4e-4 in y.
  CHECK((mean - centre).cwiseAbs().maxCoeff() < 4e-3);
  for (int k = 0; k < 4; ++k) {
    CHECK(low[k] < Pusher::workspace_low[k % 2] + 0.002);
    CHECK(high[k] > Pusher::workspace_high[k % 2] - 0.002);
  }
}

TEST_CASE("pusher: goal helpers and the success metric use the puck only") {
  CHECK(Pusher::success_threshold == 0.05);
  const V4 observation(0.1, 0.6, -0.05, 0.55);
  CHECK(Pusher::achieved_goal(observation) == observation);
  // The hand parts differ a lot; only the puck's 0.03-0.04-0.05 triangle counts.
  CHECK(Pusher::goal_distance(V4(-0.2, 0.5, 0.0, 0.6), V4(0.2, 0.7, 0.03, 0.64)) == doctest::Approx(0.05));
  CHECK(Pusher::goal_distance(V4(0.0, 0.6, 0.1, 0.6), V4(0.15, 0.55, 0.1, 0.6)) == 0.0);
  Pusher env;
  Rng rng(0);
  env.reset(rng);
  const auto result = env.step(V2(1.0, 0.0));
  CHECK(result.reward == 0.0);
  CHECK_FALSE(result.terminated);
  CHECK_FALSE(result.truncated);
}

TEST_CASE("pusher: hand and puck stay in the workspace under random actions") {
  Discretized<Pusher, 3> discrete;
  Pusher& env = discrete.inner();
  Rng rng(3);
  bool inside_always = true, motion_bounded = true, apart = true, finite = true;
  double farthest_push = 0.0, largest_excess = -1.0;
  for (int episode = 0; episode < 60; ++episode) {
    V4 previous = env.reset(rng);
    const V2 puck_start = puck_of(previous);
    for (int t = 0; t < 50; ++t) {
      // Half the episodes with GCSL's 9 discrete actions, half with continuous ones.
      V2 action;
      V4 next;
      if (episode % 2 == 0) {
        const int a = static_cast<int>(rng.below(Discretized<Pusher, 3>::num_actions));
        action = Discretized<Pusher, 3>::continuous_action(a);
        next = discrete.step(a).observation;
      } else {
        action = V2(rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2));
        next = env.step(action).observation;
      }
      finite = finite && next.allFinite();
      inside_always = inside_always && inside(hand_of(next), hand_edge_tolerance) && inside(puck_of(next), 0.0);
      apart = apart && (hand_of(next) - puck_of(next)).norm() > Pusher::min_hand_puck_distance - 0.002;
      // Contact may deflect the hand along the puck, but not farther than it was sent.
      const double excess =
          (hand_of(next) - hand_of(previous)).norm() - commanded_motion(hand_of(previous), action).norm();
      largest_excess = std::max(largest_excess, excess);
      motion_bounded = motion_bounded && excess < 1e-3;
      farthest_push = std::max(farthest_push, (puck_of(next) - puck_start).norm());
      previous = next;
    }
  }
  INFO("largest excess of hand motion over the command " << largest_excess);
  CHECK(finite);
  CHECK(inside_always);
  CHECK(apart);
  CHECK(motion_bounded);
  CHECK_FALSE(mujoco_warned(env));
  CHECK(farthest_push > 0.05);  // random play does push the puck, so contacts are exercised
}

TEST_CASE("pusher: the hand moves at most 0.02 per axis and step, the full 0.02 when free") {
  Pusher env;
  place(env, V2(-0.1, 0.6), V2(0.19, 0.69));  // the puck parked far away in a corner
  Rng rng(5);
  double largest = 0.0;
  for (int t = 0; t < 300; ++t) {
    const V2 hand = hand_of(env.observation());
    V2 action(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5));
    if (hand.x() > 0.05) action.x() = -1.0;  // stay at least 0.14 from the puck
    const V2 moved = hand_of(env.step(action).observation) - hand;
    largest = std::max(largest, moved.cwiseAbs().maxCoeff());
  }
  CHECK(largest <= Pusher::action_scale + tracking_tolerance);
  CHECK(largest > Pusher::action_scale - 0.001);
  CHECK(puck_of(env.observation()) == V2(0.19, 0.69));  // untouched
  // Straight full-speed steps cover 0.02 each; the first, from rest, nearly so.
  place(env, V2(-0.18, 0.52), V2(0.19, 0.69));
  for (int t = 0; t < 8; ++t) {
    const V2 hand = hand_of(env.observation());
    const V2 moved = hand_of(env.step(V2(1.0, 1.0)).observation) - hand;
    CAPTURE(t);
    for (int k = 0; k < 2; ++k) {
      CHECK(moved[k] <= Pusher::action_scale + tracking_tolerance);
      CHECK(moved[k] > (t == 0 ? 0.019 : 0.0199));
    }
  }
  // Actions beyond the box are clamped to it.
  Pusher clamped, unit;
  place(clamped, V2(-0.1, 0.6), V2(0.19, 0.69));
  place(unit, V2(-0.1, 0.6), V2(0.19, 0.69));
  CHECK(clamped.step(V2(5.0, -7.0)).observation == unit.step(V2(1.0, -1.0)).observation);
  // The hand stops at the workspace edge.
  place(env, V2(0.15, 0.55), V2(-0.19, 0.69));
  for (int t = 0; t < 10; ++t) env.step(V2(1.0, -1.0));
  CHECK(hand_of(env.observation()).x() == doctest::Approx(0.2).epsilon(1e-4));
  CHECK(hand_of(env.observation()).y() == doctest::Approx(0.5).epsilon(1e-4));
}

TEST_CASE("pusher: the hand pushes the puck in a straight line without sinking into it") {
  Pusher env;
  place(env, V2(-0.15, 0.6), V2(-0.08, 0.6));
  for (int t = 0; t < 10; ++t) {
    const V4 observation = env.step(V2(1.0, 0.0)).observation;
    if (t >= 2) {
      const double gap = puck_of(observation).x() - hand_of(observation).x();
      CHECK(gap == doctest::Approx(Pusher::min_hand_puck_distance).epsilon(0.02));  // within 1 mm
      CHECK(puck_of(observation).y() == doctest::Approx(0.6).epsilon(1e-6));
    }
  }
  const double puck_x = puck_of(env.observation()).x();
  CHECK(puck_x > -0.08 + 0.17);  // 10 steps of 0.02, less the 0.015 gap closed first
  // Once the hand stops, friction stops the puck within a few millimetres.
  for (int t = 0; t < 5; ++t) env.step(V2::Zero());
  const double coasted = puck_of(env.observation()).x() - puck_x;
  CHECK(coasted >= 0.0);
  CHECK(coasted < 0.01);
  const V2 rest = puck_of(env.observation());
  for (int t = 0; t < 5; ++t) env.step(V2::Zero());
  CHECK((puck_of(env.observation()) - rest).norm() < 1e-6);  // dry friction holds it still
}

TEST_CASE("pusher: a scripted push brings the puck to its goal") {
  Pusher env;
  const std::array<V2, 3> targets = {V2(0.05, 0.62), V2(-0.04, 0.69), V2(0.12, 0.55)};
  for (std::uint64_t seed = 0; seed < 3; ++seed) {
    for (const V2& target : targets) {
      Rng rng(seed);
      const V2 start = puck_of(env.reset(rng));
      push_puck_to(env, target, 50);  // one GCSL episode
      const V4 final_observation = env.observation();
      const V4 goal(0.0, 0.6, target.x(), target.y());  // the hand part does not count
      CAPTURE(seed);
      CAPTURE(target.transpose());
      CHECK((start - target).norm() > 0.1);
      CHECK(Pusher::goal_distance(Pusher::achieved_goal(final_observation), goal) < Pusher::success_threshold);
      CHECK(Pusher::goal_distance(Pusher::achieved_goal(final_observation), goal) < 0.025);
    }
  }
}

TEST_CASE("pusher: the same seed gives the same trajectory") {
  Pusher a, b, c;
  Rng rng_a(42), rng_b(42), rng_c(43);
  const auto first = random_rollout(a, rng_a, 10, 50);
  CHECK(first == random_rollout(b, rng_b, 10, 50));  // bit for bit
  CHECK(first != random_rollout(c, rng_c, 10, 50));
}

TEST_CASE("pusher: state() / set_state() and copies resume bit for bit") {
  Pusher env;
  Rng rng(5);
  env.reset(rng);
  for (int t = 0; t < 6; ++t) env.step(V2(1.0, 1.0));  // into the puck: contacts are live
  const auto checkpoint = env.state();
  CHECK_FALSE(checkpoint.qvel.isZero());
  Pusher copy = env;
  std::vector<V2> actions;
  for (int t = 0; t < 30; ++t) actions.emplace_back(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
  std::vector<V4> original, resumed, copied;
  for (const V2& a : actions) original.push_back(env.step(a).observation);
  for (const V2& a : actions) copied.push_back(copy.step(a).observation);
  env.set_state(checkpoint);
  CHECK(env.state() == checkpoint);
  for (const V2& a : actions) resumed.push_back(env.step(a).observation);
  CHECK(original == resumed);
  CHECK(original == copied);
}
