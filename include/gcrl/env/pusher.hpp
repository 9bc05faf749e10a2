// The GCSL Sawyer push task (Ghosh et al., "Learning to Reach Goals via Iterated Supervised
// Learning", env key `pusher`: multiworld's SawyerPushAndReachXYEnv, config 'fixed_start') on
// MuJoCo 2.2, with the project's own model instead of the Sawyer arm.
//
// A hand (the end effector: a vertical capsule of radius 0.015 at height 0.06) moves in the
// table plane and pushes a puck (a cylinder of radius 0.04 at height 0.02, on two slide joints
// with viscous and dry friction). The hand follows a mocap target through a weld: each step
// sends it 0.02 * action per axis (action in [-1, 1]^2) from where it is, clipped to the
// workspace x in [-0.2, 0.2], y in [0.5, 0.7], over frame_skip = 20 physics steps of
// 0.0025 s (gcrl/env/mocap_hand.hpp). The puck's centre is kept in the same box (the
// reference's invisible wall) by joint limits.
// Observation and goal are (hand x, hand y, puck x, puck y); success is the puck alone within
// 0.05 of the goal's puck position (the reference's metric on dims 2:4). Reward is always 0
// and episodes never end by themselves: the algorithm owns the 50-step horizon.
//
// Starts (reference): hand ~ U([-0.20, -0.17] x [0.50, 0.53]), puck ~ U([-0.17, -0.10] x
// [0.53, 0.60]), the puck redrawn while it would overlap the hand (centres closer than
// 0.055 = 0.04 + 0.015). Goals: hand and puck each uniform over the workspace, redrawn
// together until they are more than 0.055 apart. Timestep and friction are this model's own
// choice; the reference does not state them. One deliberate difference: the reference adds
// the action to the mocap position, so a blocked hand winds its target up (up to the box
// edge) and leaps when it slips free; here each step starts from the hand, so the hand never
// moves more than 0.02 per axis in free space, nor farther than sent when it slides on the puck.
#pragma once

#include <mujoco/mujoco.h>

#include <algorithm>
#include <array>
#include <cassert>
#include <string_view>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/mocap_hand.hpp"
#include "gcrl/env/mujoco_model.hpp"

namespace gcrl::env {

namespace detail {

// Why these numbers:
// - Gravity is off: nothing moves vertically (hand and puck slide in the plane), so it would
//   only add work. The slide joints' origins are the world origin, so qpos is world (x, y).
// - The weld has a 0.01 s time constant (four physics steps), critically damped: with the
//   target's lead the hand runs on the commanded path and stops where it was sent. Its
//   impedance is low (0.5; free tracking does not depend on it) so that a hand pressing the
//   puck into the workspace edge gives way itself rather than the contact or the puck's limit.
// - Contacts and joint limits are stiff (time constant two physics steps, MuJoCo's stability
//   floor; impedance 0.99 and 0.9999): the hand sinks less than a millimetre into the puck.
// - A puck driven into its limit at full speed still overshoots it by about 1 mm, so the
//   puck's limits sit 2 mm inside the workspace: its centre never leaves the reference box.
// - The puck (0.1 kg, ten times lighter than the hand) has damping 4 (it coasts about half a
//   centimetre once the hand stops) and frictionloss 0.5 (it stays put when untouched).
// - Warm start is off so that (qpos, qvel) is the whole state (see state()).
inline constexpr std::string_view pusher_mjcf = R"(<mujoco model="gcrl_pusher">
  <compiler autolimits="true" angle="radian"/>
  <option timestep="0.0025" gravity="0 0 0">
    <flag warmstart="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="0.3 0.005 0.0001"
          solref="0.005 1" solimp="0.99 0.99 0.001"/>
    <joint type="slide" limited="true" solreflimit="0.005 1" solimplimit="0.9999 0.9999 0.001"/>
    <default class="collider">
      <geom contype="1" conaffinity="1"/>
    </default>
  </default>
  <worldbody>
    <geom name="table" type="box" pos="0 0.6 -0.01" size="0.3 0.2 0.01" rgba="0.6 0.5 0.4 1"/>
    <body name="hand_target" mocap="true" pos="0 0 0.06">
      <geom name="hand_target" type="sphere" size="0.005" rgba="0 1 0 0.3"/>
    </body>
    <body name="hand" pos="0 0 0.06">
      <joint name="hand_x" axis="1 0 0" range="-0.2 0.2"/>
      <joint name="hand_y" axis="0 1 0" range="0.5 0.7"/>
      <geom name="end_effector" class="collider" type="capsule" fromto="0 0 -0.05 0 0 0"
            size="0.015" mass="1" rgba="0.8 0.2 0.2 1"/>
    </body>
    <body name="puck" pos="0 0 0.02">
      <joint name="puck_x" axis="1 0 0" range="-0.198 0.198" damping="4" frictionloss="0.5"/>
      <joint name="puck_y" axis="0 1 0" range="0.502 0.698" damping="4" frictionloss="0.5"/>
      <geom name="puck" class="collider" type="cylinder" size="0.04 0.02" mass="0.1"
            rgba="0.2 0.2 0.8 1"/>
    </body>
  </worldbody>
  <equality>
    <weld name="hand_to_target" body1="hand_target" body2="hand" relpose="0 0 0 1 0 0 0"
          solref="0.01 1" solimp="0.5 0.5 0.001"/>
  </equality>
</mujoco>
)";

}  // namespace detail

class Pusher {
 public:
  static constexpr int obs_dim = 4;
  static constexpr int goal_dim = 4;
  static constexpr int action_dim = 2;
  static constexpr double action_low = -1.0;
  static constexpr double action_high = 1.0;
  static constexpr double success_threshold = 0.05;
  static constexpr int frame_skip = 20;
  static constexpr double action_scale = 0.02;  // hand motion per step and axis at |action| = 1

  static constexpr double hand_z = 0.06;
  static constexpr double puck_z = 0.02;
  static constexpr double puck_radius = 0.04;
  static constexpr double end_effector_radius = 0.015;
  static constexpr double min_hand_puck_distance = puck_radius + end_effector_radius;  // 0.055

  // (x, y) boxes of the reference; the workspace bounds both the hand and the puck's centre.
  static constexpr std::array<double, 2> workspace_low = {-0.2, 0.5};
  static constexpr std::array<double, 2> workspace_high = {0.2, 0.7};
  static constexpr std::array<double, 2> hand_start_low = {-0.20, 0.50};
  static constexpr std::array<double, 2> hand_start_high = {-0.17, 0.53};
  static constexpr std::array<double, 2> puck_start_low = {-0.17, 0.53};
  static constexpr std::array<double, 2> puck_start_high = {-0.10, 0.60};

  using Observation = Vec<double, obs_dim>;
  using Goal = Vec<double, goal_dim>;
  using Action = Vec<double, action_dim>;

  // The whole physical state (warm start is disabled, and each step re-bases the mocap target
  // on the hand): joint positions and velocities (hand x, hand y, puck x, puck y).
  struct PhysicsState {
    Vec<double, 4> qpos = Vec<double, 4>::Zero();
    Vec<double, 4> qvel = Vec<double, 4>::Zero();
    friend bool operator==(const PhysicsState&, const PhysicsState&) = default;
  };

  Pusher() : data_(shared_model()), lead_time_(detail::weld_lead_time(data_.model(), 0)) {
    [[maybe_unused]] const mjModel* m = data_.model();
    assert(m->nq == 4 && m->nv == 4 && m->nmocap == 1 && m->nu == 0);
    assert(m->jnt_qposadr[mj_name2id(m, mjOBJ_JOINT, "puck_y")] == 3);
  }

  static constexpr const char* env_name() { return "pusher"; }
  const char* name() const { return env_name(); }

  // The compiled model, loaded once and shared by every instance.
  static const ModelHandle& shared_model() {
    static const ModelHandle model = load_model_from_xml(detail::pusher_mjcf, "pusher.xml");
    return model;
  }

  // Starts a new episode at rest: hand and puck from the reference's start boxes.
  Observation reset(Rng& rng) {
    PhysicsState state;
    state.qpos.head<2>() = uniform_point(rng, hand_start_low, hand_start_high);
    do {
      state.qpos.tail<2>() = uniform_point(rng, puck_start_low, puck_start_high);
    } while ((state.qpos.tail<2>() - state.qpos.head<2>()).norm() <= min_hand_puck_distance);
    set_state(state);
    return observation();
  }

  // Moves the hand by action_scale * action (clamped to [-1, 1]) within the workspace over
  // frame_skip physics steps.
  StepResult<Observation> step(const Action& action) {
    assert(action.allFinite());
    mjData* d = data_.get();
    std::array<double, 2> start{}, end{};
    for (int axis = 0; axis < 2; ++axis) {
      const double delta = action_scale * std::clamp(action[axis], action_low, action_high);
      start[axis] = d->qpos[axis];
      end[axis] = std::clamp(start[axis] + delta, workspace_low[axis], workspace_high[axis]);
    }
    detail::drive_mocap_hand<2>(data_.model(), d, 0, start, end, frame_skip, lead_time_);
    return {observation(), 0.0, false, false};
  }

  // Hand and puck uniform over the workspace, redrawn together until they do not overlap.
  Goal sample_goal(Rng& rng) const {
    Goal goal;
    do {
      goal.head<2>() = uniform_point(rng, workspace_low, workspace_high);
      goal.tail<2>() = uniform_point(rng, workspace_low, workspace_high);
    } while ((goal.tail<2>() - goal.head<2>()).norm() <= min_hand_puck_distance);
    return goal;
  }

  static Goal achieved_goal(const Observation& observation) { return observation; }
  // The reference's success metric: the puck's distance only (dims 2:4).
  static double goal_distance(const Goal& achieved, const Goal& goal) {
    return (achieved.tail<2>() - goal.tail<2>()).norm();
  }

  Observation observation() const {
    const mjData* d = data_.get();
    return Observation(d->qpos[0], d->qpos[1], d->qpos[2], d->qpos[3]);
  }

  PhysicsState state() const {
    const mjData* d = data_.get();
    PhysicsState state;
    state.qpos = Eigen::Map<const Vec<double, 4>>(d->qpos);
    state.qvel = Eigen::Map<const Vec<double, 4>>(d->qvel);
    return state;
  }

  // Restores a state from state() (or any state); time resets, the target sits on the hand.
  void set_state(const PhysicsState& state) {
    const mjModel* m = data_.model();
    mjData* d = data_.get();
    mj_resetData(m, d);
    Eigen::Map<Vec<double, 4>>(d->qpos) = state.qpos;
    Eigen::Map<Vec<double, 4>>(d->qvel) = state.qvel;
    d->mocap_pos[0] = state.qpos[0];
    d->mocap_pos[1] = state.qpos[1];
    d->mocap_pos[2] = hand_z;
    mj_forward(m, d);  // positions and contacts consistent with the new state
  }

  // Direct access for tests, benchmarks and rendering.
  const mjModel* model() const { return data_.model(); }
  mjData* data() { return data_.get(); }
  const mjData* data() const { return data_.get(); }

 private:
  static Vec<double, 2> uniform_point(Rng& rng, const std::array<double, 2>& low,
                                      const std::array<double, 2>& high) {
    const double x = rng.uniform(low[0], high[0]);
    const double y = rng.uniform(low[1], high[1]);
    return Vec<double, 2>(x, y);  // drawn in sequence: x first, whatever the compiler's order
  }

  SimData data_;
  double lead_time_;
};

static_assert(GoalEnv<Pusher>);
static_assert(ContinuousActions<Pusher>);

}  // namespace gcrl::env
