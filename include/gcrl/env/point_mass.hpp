// The GCSL point-mass navigation task (Ghosh et al., "Learning to Reach Goals via Iterated
// Supervised Learning", pointmass_empty / pointmass_rooms) on MuJoCo 2.2.
//
// A sphere (radius 0.05, mass 0.01) on two damped slide joints is pushed by two motors
// (force in [-1, 1]) inside a 1.2 x 1.2 room. Rooms adds the four-room walls on x = 0 and
// y = 0 with doors of width 0.2 centred at (0, ±0.3) and (±0.3, 0). The observation and the
// goal are the ball's (x, y). One environment step is frame_skip = 5 physics steps of 0.01 s.
// Reward is always 0 (GCSL uses none) and episodes never end by themselves: the algorithm
// owns the 50-step horizon, as in the reference.
//
// Physics facts (tests/env/test_point_mass.cpp checks them): MuJoCo's Euler integrator treats
// joint damping implicitly, so with ctrl = 0 the velocity halves every physics step
// (v <- v * m / (m + h b) = v / 2 for m = 0.01, b = 1, h = 0.01); under full force it tends
// to force / damping = 1 per axis, i.e. 0.05 per environment step.
#pragma once

#include <mujoco/mujoco.h>

#include <algorithm>
#include <cassert>
#include <cmath>
#include <string>
#include <string_view>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/mujoco_model.hpp"

namespace gcrl::env {

enum class Layout { Empty, Rooms };

namespace detail {

// Contacts: frictionless (condim 1), so the ball slides along a wall instead of sticking to
// it. The default soft-contact time constant 0.02 s is twice the timestep (MuJoCo's stability
// rule); under the full motor force a wall is penetrated by about 2 mm, and at the top speed
// (1.41 per second) the ball moves 0.014 per physics step, far less than the 0.16 it would
// need to cross a wall, so it cannot tunnel. Warm start is off so that (qpos, qvel) is the
// whole physical state: a checkpoint restores a trajectory bit for bit.
inline constexpr std::string_view point_mass_header = R"(<mujoco model="gcrl_point_mass">
  <compiler autolimits="true" angle="radian"/>
  <option timestep="0.01" integrator="Euler" gravity="0 0 0">
    <flag warmstart="disable"/>
  </option>
  <default>
    <geom condim="1" contype="1" conaffinity="1"/>
    <joint type="slide" damping="1" limited="false"/>
    <motor gear="1" ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <body name="particle" pos="0 0 0">
      <joint name="slide_x" axis="1 0 0"/>
      <joint name="slide_y" axis="0 1 0"/>
      <geom name="particle" type="sphere" size="0.05" mass="0.01"/>
    </body>
    <geom name="wall_bottom" type="capsule" size="0.03" fromto="-0.6 -0.6 0  0.6 -0.6 0"/>
    <geom name="wall_top"    type="capsule" size="0.03" fromto="-0.6  0.6 0  0.6  0.6 0"/>
    <geom name="wall_left"   type="capsule" size="0.03" fromto="-0.6 -0.6 0 -0.6  0.6 0"/>
    <geom name="wall_right"  type="capsule" size="0.03" fromto=" 0.6 -0.6 0  0.6  0.6 0"/>
)";

// Four-room walls: on y = 0 and x = 0, each from ±0.6 to ±0.4 and from -0.2 to 0.2.
inline constexpr std::string_view point_mass_rooms_walls = R"(
    <geom name="room_y0_left"   type="capsule" size="0.03" fromto="-0.6 0 0 -0.4 0 0"/>
    <geom name="room_y0_centre" type="capsule" size="0.03" fromto="-0.2 0 0  0.2 0 0"/>
    <geom name="room_y0_right"  type="capsule" size="0.03" fromto=" 0.4 0 0  0.6 0 0"/>
    <geom name="room_x0_bottom" type="capsule" size="0.03" fromto="0 -0.6 0 0 -0.4 0"/>
    <geom name="room_x0_centre" type="capsule" size="0.03" fromto="0 -0.2 0 0  0.2 0"/>
    <geom name="room_x0_top"    type="capsule" size="0.03" fromto="0  0.4 0 0  0.6 0"/>
)";

inline constexpr std::string_view point_mass_footer = R"(  </worldbody>
  <actuator>
    <motor name="push_x" joint="slide_x"/>
    <motor name="push_y" joint="slide_y"/>
  </actuator>
</mujoco>
)";

}  // namespace detail

template <Layout L>
class PointMass {
 public:
  static constexpr int obs_dim = 2;
  static constexpr int goal_dim = 2;
  static constexpr int action_dim = 2;
  static constexpr double action_low = -1.0;
  static constexpr double action_high = 1.0;
  static constexpr double success_threshold = 0.08;
  static constexpr int frame_skip = 5;
  static constexpr Layout layout = L;

  // Start box and goal grid of the reference (fixed_start, Room.XY(n=50) with a 0.04 inset).
  static constexpr double start_low = -0.33;
  static constexpr double start_high = -0.27;
  static constexpr int goal_grid_size = 50;
  static constexpr double goal_extent = 0.56;

  using Observation = Vec<double, obs_dim>;
  using Goal = Vec<double, goal_dim>;
  using Action = Vec<double, action_dim>;

  // The whole physical state (warm start is disabled, so nothing else carries over).
  struct PhysicsState {
    Vec<double, 2> qpos = Vec<double, 2>::Zero();
    Vec<double, 2> qvel = Vec<double, 2>::Zero();
    friend bool operator==(const PhysicsState&, const PhysicsState&) = default;
  };

  PointMass() : data_(shared_model()) {
    assert(data_.model()->nq == 2 && data_.model()->nv == 2 && data_.model()->nu == 2);
  }

  static constexpr const char* env_name() {
    return L == Layout::Empty ? "pointmass-empty" : "pointmass-rooms";
  }
  const char* name() const { return env_name(); }

  // The compiled model, loaded once per layout and shared by every instance.
  static const ModelHandle& shared_model() {
    static const ModelHandle model = load_model_from_xml(mjcf(), std::string(env_name()) + ".xml");
    return model;
  }

  static std::string mjcf() {
    std::string xml(detail::point_mass_header);
    if constexpr (L == Layout::Rooms) xml += detail::point_mass_rooms_walls;
    xml += detail::point_mass_footer;
    return xml;
  }

  // Starts a new episode: the ball at rest, uniform in [-0.33, -0.27]^2.
  Observation reset(Rng& rng) {
    PhysicsState state;
    state.qpos.x() = rng.uniform(start_low, start_high);
    state.qpos.y() = rng.uniform(start_low, start_high);
    set_state(state);
    return observation();
  }

  // Applies `action` (motor forces, clamped to [-1, 1]) for frame_skip physics steps.
  StepResult<Observation> step(const Action& action) {
    assert(action.allFinite());
    mjData* d = data_.get();
    d->ctrl[0] = std::clamp(action.x(), action_low, action_high);
    d->ctrl[1] = std::clamp(action.y(), action_low, action_high);
    for (int i = 0; i < frame_skip; ++i) mj_step(data_.model(), d);
    return {observation(), 0.0, false, false};
  }

  // A goal uniform over the 50 x 50 grid on [-0.56, 0.56]^2 (points inside walls included).
  Goal sample_goal(Rng& rng) const {
    const auto ix = static_cast<int>(rng.below(goal_grid_size));
    const auto iy = static_cast<int>(rng.below(goal_grid_size));
    return Goal(grid_coordinate(ix), grid_coordinate(iy));
  }
  static constexpr double grid_coordinate(int index) {
    return -goal_extent + 2.0 * goal_extent * index / (goal_grid_size - 1);
  }

  static Goal achieved_goal(const Observation& observation) { return observation; }
  static double goal_distance(const Goal& achieved, const Goal& goal) {
    return (achieved - goal).norm();
  }

  Observation observation() const {
    const mjData* d = data_.get();
    return Observation(d->qpos[0], d->qpos[1]);
  }

  PhysicsState state() const {
    const mjData* d = data_.get();
    PhysicsState state;
    state.qpos = Vec<double, 2>(d->qpos[0], d->qpos[1]);
    state.qvel = Vec<double, 2>(d->qvel[0], d->qvel[1]);
    return state;
  }

  // Restores a state from state() (or any position and velocity); time and controls reset.
  void set_state(const PhysicsState& state) {
    const mjModel* m = data_.model();
    mjData* d = data_.get();
    mj_resetData(m, d);
    d->qpos[0] = state.qpos.x();
    d->qpos[1] = state.qpos.y();
    d->qvel[0] = state.qvel.x();
    d->qvel[1] = state.qvel.y();
    mj_forward(m, d);  // positions, contacts and sensors consistent with the new state
  }

  // Direct access for tests, benchmarks and rendering.
  const mjModel* model() const { return data_.model(); }
  mjData* data() { return data_.get(); }
  const mjData* data() const { return data_.get(); }

 private:
  SimData data_;
};

static_assert(GoalEnv<PointMass<Layout::Empty>>);
static_assert(GoalEnv<PointMass<Layout::Rooms>>);
static_assert(ContinuousActions<PointMass<Layout::Rooms>>);

}  // namespace gcrl::env
