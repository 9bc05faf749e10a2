// The GCSL door-opening task (Ghosh et al., "Learning to Reach Goals via Iterated Supervised
// Learning", env key `door`: multiworld's SawyerDoorHookEnv, sawyer_door_pull_hook.xml) on
// MuJoCo 2.2, with the project's own model instead of the Sawyer arm.
//
// A hand with a hook (a vertical rod of radius 0.01 reaching 0.08 below the hand) faces a
// door on a vertical hinge at (0.10, 0.67). The door's handle is a horizontal bar 0.06 in
// front of the door, 0.12 above the floor, from 0.02 to 0.26 out from the hinge. Lowered
// between the bar and the door, the hook catches the bar, and pulling it towards the robot
// (-y) swings the door open, up to its stop at 0.83 rad. The hand follows a mocap target
// through a weld: each step sends it 0.02 * action per axis (action in [-1, 1]^3) from where
// it is, within the reference's hand box (-0.1, 0.45, 0.1) to (0.05, 0.65, 0.25), over
// frame_skip = 50 physics steps of 0.0025 s (gcrl/env/mocap_hand.hpp; as in pusher.hpp, the
// step starts from the hand rather than from the reference's accumulated mocap position).
// Observation: (hand x, y, z, door angle); goal: the door angle, uniform in [0, 0.83];
// success within 0.05 rad. Reward is always 0 and episodes never end by themselves: the
// algorithm owns the 50-step horizon.
//
// Reset (reference): the hand at (-0.05, 0.635, 0.225), the door shut. The start is fixed,
// so reset(rng) draws nothing; the seed acts through the goals and the policy. There the hook
// is just above the bar, in the gap between bar and door: two steps down engage it. The
// geometry, timestep and friction are this model's own choice; the reference gives only the
// boxes, the reset and the angle range. A hook held 0.15 out from the hinge stays inside the
// hand box while the door turns through 0.83 rad (it ends near (0.04, 0.53)); pulled straight
// back, the hook slides out along the bar to the outer post and opens the door to its stop.
// Only when the door swings into a hook held at the box edge is the hand pressed past it, by
// about a millimetre at most (its joint limits are soft constraints like any other).
#pragma once

#include <mujoco/mujoco.h>

#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>
#include <string_view>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/mocap_hand.hpp"
#include "gcrl/env/mujoco_model.hpp"

namespace gcrl::env {

namespace detail {

// Why these numbers (pusher.hpp explains the weld and the stiff contacts and limits):
// - Gravity is off: the door turns about a vertical axis and the hand is held by its weld,
//   so gravity would only make the hand sag. The hand's slide joints start at the world
//   origin, so their qpos is the hand's world (x, y, z).
// - The door (1 kg) has hinge damping 1 and frictionloss 0.05: it coasts about 0.02 rad
//   when the hook stops and then stays where it is, so a goal angle can be held.
// - Only the hook collides with the door (the palm is visual), and nothing else is in the
//   scene, so the hand cannot get stuck on anything but the door.
inline constexpr std::string_view door_mjcf = R"(<mujoco model="gcrl_door">
  <compiler autolimits="true" angle="radian"/>
  <option timestep="0.0025" gravity="0 0 0">
    <flag warmstart="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="0.3 0.005 0.0001"
          solref="0.005 1" solimp="0.99 0.99 0.001"/>
    <joint limited="true" solreflimit="0.005 1" solimplimit="0.9999 0.9999 0.001"/>
    <default class="collider">
      <geom contype="1" conaffinity="1"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="box" pos="0 0.55 -0.01" size="0.35 0.3 0.01" rgba="0.6 0.5 0.4 1"/>
    <geom name="frame" type="box" pos="0.115 0.67 0.15" size="0.005 0.02 0.15" rgba="0.4 0.3 0.2 1"/>
    <body name="hand_target" mocap="true" pos="0 0 0">
      <geom name="hand_target" type="sphere" size="0.005" rgba="0 1 0 0.3"/>
    </body>
    <body name="hand" pos="0 0 0">
      <joint name="hand_x" type="slide" axis="1 0 0" range="-0.1 0.05"/>
      <joint name="hand_y" type="slide" axis="0 1 0" range="0.45 0.65"/>
      <joint name="hand_z" type="slide" axis="0 0 1" range="0.1 0.25"/>
      <geom name="palm" type="box" pos="0 0 0.02" size="0.02 0.02 0.02" mass="0.5" rgba="0.8 0.2 0.2 1"/>
      <geom name="hook" class="collider" type="capsule" fromto="0 0 0 0 0 -0.08" size="0.01"
            mass="0.5" rgba="0.8 0.2 0.2 1"/>
    </body>
    <body name="door" pos="0.10 0.67 0">
      <joint name="door_hinge" type="hinge" axis="0 0 1" range="0 0.83" damping="1" frictionloss="0.05"/>
      <geom name="panel" class="collider" type="box" pos="-0.15 0 0.15" size="0.15 0.01 0.15"
            mass="1" rgba="0.7 0.6 0.5 1"/>
      <geom name="handle_bar" class="collider" type="capsule" fromto="-0.02 -0.07 0.12 -0.26 -0.07 0.12"
            size="0.01" mass="0.05" rgba="0.3 0.3 0.3 1"/>
      <geom name="handle_inner_post" class="collider" type="capsule" fromto="-0.02 -0.07 0.12 -0.02 -0.01 0.12"
            size="0.01" mass="0.01" rgba="0.3 0.3 0.3 1"/>
      <geom name="handle_outer_post" class="collider" type="capsule" fromto="-0.26 -0.07 0.12 -0.26 -0.01 0.12"
            size="0.01" mass="0.01" rgba="0.3 0.3 0.3 1"/>
    </body>
  </worldbody>
  <equality>
    <weld name="hand_to_target" body1="hand_target" body2="hand" relpose="0 0 0 1 0 0 0"
          solref="0.01 1" solimp="0.5 0.5 0.001"/>
  </equality>
</mujoco>
)";

}  // namespace detail

class Door {
 public:
  static constexpr int obs_dim = 4;
  static constexpr int goal_dim = 1;
  static constexpr int action_dim = 3;
  static constexpr double action_low = -1.0;
  static constexpr double action_high = 1.0;
  static constexpr double success_threshold = 0.05;  // rad
  static constexpr int frame_skip = 50;
  static constexpr double action_scale = 0.02;  // hand motion per step and axis at |action| = 1

  static constexpr std::array<double, 3> hand_low = {-0.1, 0.45, 0.1};
  static constexpr std::array<double, 3> hand_high = {0.05, 0.65, 0.25};
  static constexpr std::array<double, 3> hand_reset = {-0.05, 0.635, 0.225};
  static constexpr double max_door_angle = 0.83;  // rad; goals are uniform in [0, max_door_angle]

  // Where the door's hinge stands and how the handle sits on the door (model geometry, for
  // scripted motions and tests).
  static constexpr std::array<double, 2> hinge_position = {0.10, 0.67};
  static constexpr double handle_standoff = 0.06;  // bar axis in front of the door face
  static constexpr double handle_height = 0.12;
  static constexpr double hook_length = 0.08;       // below the hand, plus the 0.01 radius

  using Observation = Vec<double, obs_dim>;
  using Goal = Vec<double, goal_dim>;
  using Action = Vec<double, action_dim>;

  // The whole physical state (warm start is disabled, and each step re-bases the mocap target
  // on the hand): joint positions and velocities (hand x, y, z, door angle).
  struct PhysicsState {
    Vec<double, 4> qpos = Vec<double, 4>::Zero();
    Vec<double, 4> qvel = Vec<double, 4>::Zero();
    friend bool operator==(const PhysicsState&, const PhysicsState&) = default;
  };

  Door() : data_(shared_model()), lead_time_(detail::weld_lead_time(data_.model(), 0)) {
    [[maybe_unused]] const mjModel* m = data_.model();
    assert(m->nq == 4 && m->nv == 4 && m->nmocap == 1 && m->nu == 0);
    assert(m->jnt_qposadr[mj_name2id(m, mjOBJ_JOINT, "door_hinge")] == 3);
  }

  static constexpr const char* env_name() { return "door"; }
  const char* name() const { return env_name(); }

  // The compiled model, loaded once and shared by every instance.
  static const ModelHandle& shared_model() {
    static const ModelHandle model = load_model_from_xml(detail::door_mjcf, "door.xml");
    return model;
  }

  // Starts a new episode: the hand at the reference's reset point, the door shut, at rest.
  Observation reset(Rng& /*rng*/) {
    PhysicsState state;
    state.qpos << hand_reset[0], hand_reset[1], hand_reset[2], 0.0;
    set_state(state);
    return observation();
  }

  // Moves the hand by action_scale * action (clamped to [-1, 1]) within the hand box over
  // frame_skip physics steps.
  StepResult<Observation> step(const Action& action) {
    assert(action.allFinite());
    mjData* d = data_.get();
    std::array<double, 3> start{}, end{};
    for (int axis = 0; axis < 3; ++axis) {
      const double delta = action_scale * std::clamp(action[axis], action_low, action_high);
      start[axis] = d->qpos[axis];
      end[axis] = std::clamp(start[axis] + delta, hand_low[axis], hand_high[axis]);
    }
    detail::drive_mocap_hand<3>(data_.model(), d, 0, start, end, frame_skip, lead_time_);
    return {observation(), 0.0, false, false};
  }

  Goal sample_goal(Rng& rng) const { return Goal::Constant(rng.uniform(0.0, max_door_angle)); }

  static Goal achieved_goal(const Observation& observation) { return Goal::Constant(observation[3]); }
  static double goal_distance(const Goal& achieved, const Goal& goal) { return std::abs(achieved[0] - goal[0]); }

  Observation observation() const {
    const mjData* d = data_.get();
    return Observation(d->qpos[0], d->qpos[1], d->qpos[2], d->qpos[3]);
  }
  double door_angle() const { return data_->qpos[3]; }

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
    for (int axis = 0; axis < 3; ++axis) d->mocap_pos[axis] = state.qpos[axis];
    mj_forward(m, d);  // positions and contacts consistent with the new state
  }

  // Direct access for tests, benchmarks and rendering.
  const mjModel* model() const { return data_.model(); }
  mjData* data() { return data_.get(); }
  const mjData* data() const { return data_.get(); }

 private:
  SimData data_;
  double lead_time_;
};

static_assert(GoalEnv<Door>);
static_assert(ContinuousActions<Door>);

}  // namespace gcrl::env
