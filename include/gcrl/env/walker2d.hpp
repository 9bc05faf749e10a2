// Gymnasium's Walker2d-v4 (= gym's Walker2d-v3 defaults, the environment of D4RL's
// walker2d-*-v2 datasets and Decision Transformer's evaluation) on MuJoCo 2.2, with the
// project's own MJCF written from the model's published numbers (reference:
// decision_transformer_d4rl_mujoco.md §4, §5.1, §5.3). The shared step, reward and reset
// live in planar_locomotion.hpp.
//
// A planar biped: the hopper's torso with two identical legs (thigh, leg, foot; right then
// left) hanging from its bottom, on root joints rootx, rootz (ref 1.25, so qpos[1] is the
// torso height) and rooty, and six motors (right thigh, leg, foot, then left; gear 100,
// ctrl in [-1, 1]). 0.002 s RK4 steps, frame_skip 4: dt = 0.008 s. The right foot's friction
// is 0.9, the left's 1.9 (v2-v4; v5 makes both 1.9).
// Observation (17): qpos[1:9] (z, torso angle, right thigh, leg, foot, left thigh, leg,
// foot), then clip(qvel, -10, 10).
// Reward: dx/dt + 1 - 1e-3 * sum(a^2); the +1 is paid on the terminating step too.
// Healthy iff 0.8 < z < 2.0 and -1 < torso angle < 1 (strict); the episode terminates when
// it is not.
// Reset: qpos = (0, 1.25, 0, ..., 0) + U(-0.005, 0.005), qvel = U(-0.005, 0.005).
//
// Masses: the inertias come from the geoms (inertiafromgeom, density 1000), as MuJoCo 2.2.2
// computes them for capsules, exactly (torso 3.665, each thigh 4.058, leg 2.781, foot 3.167;
// 23.677 kg in all). D4RL's data were generated on MuJoCo 2.0, which approximated a capsule
// by a cylinder of length 2h + r (22.698 kg in all), so these dynamics, like Gymnasium v4's,
// differ slightly from the ones that produced the datasets.
#pragma once

#include <string_view>

#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/planar_locomotion.hpp"

namespace gcrl::env {

namespace detail {

// Body geoms have conaffinity 0, so they collide with the floor only (conaffinity 1), never
// with each other: the two legs pass through one another. Contact friction is the larger of
// the pair's, so a foot on the floor gets max(0.9, 0.7) or max(1.9, 0.7).
inline constexpr std::string_view walker2d_mjcf = R"(<mujoco model="gcrl_walker2d">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.002" integrator="RK4" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" limited="true" armature="0.01" damping="0.1"/>
    <geom contype="1" conaffinity="0" condim="3" density="1000" friction="0.7 0.1 0.1"
          rgba="0.8 0.6 0.4 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="100"/>
    <default class="root">
      <joint limited="false" armature="0" damping="0" stiffness="0"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="40 40 40" conaffinity="1" rgba="0.8 0.9 0.8 1"/>
    <body name="torso" pos="0 0 1.25">
      <joint name="rootx" class="root" type="slide" axis="1 0 0"/>
      <joint name="rootz" class="root" type="slide" axis="0 0 1" ref="1.25"/>
      <joint name="rooty" class="root" type="hinge" axis="0 1 0"/>
      <geom name="torso" type="capsule" fromto="0 0 -0.2 0 0 0.2" size="0.05" friction="0.9"/>
      <body name="thigh" pos="0 0 -0.2">
        <joint name="thigh_joint" axis="0 -1 0" range="-150 0"/>
        <geom name="thigh" type="capsule" fromto="0 0 -0.45 0 0 0" size="0.05" friction="0.9"/>
        <body name="leg" pos="0 0 -0.45">
          <joint name="leg_joint" axis="0 -1 0" range="-150 0"/>
          <geom name="leg" type="capsule" fromto="0 0 -0.5 0 0 0" size="0.04" friction="0.9"/>
          <body name="foot" pos="0 0 -0.5">
            <joint name="foot_joint" axis="0 -1 0" range="-45 45"/>
            <geom name="foot" type="capsule" fromto="0 0 0 0.2 0 0" size="0.06" friction="0.9"/>
          </body>
        </body>
      </body>
      <body name="thigh_left" pos="0 0 -0.2">
        <joint name="thigh_left_joint" axis="0 -1 0" range="-150 0"/>
        <geom name="thigh_left" type="capsule" fromto="0 0 -0.45 0 0 0" size="0.05" friction="0.9"/>
        <body name="leg_left" pos="0 0 -0.45">
          <joint name="leg_left_joint" axis="0 -1 0" range="-150 0"/>
          <geom name="leg_left" type="capsule" fromto="0 0 -0.5 0 0 0" size="0.04" friction="0.9"/>
          <body name="foot_left" pos="0 0 -0.5">
            <joint name="foot_left_joint" axis="0 -1 0" range="-45 45"/>
            <geom name="foot_left" type="capsule" fromto="0 0 0 0.2 0 0" size="0.06" friction="1.9"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="thigh_joint" joint="thigh_joint"/>
    <motor name="leg_joint" joint="leg_joint"/>
    <motor name="foot_joint" joint="foot_joint"/>
    <motor name="thigh_left_joint" joint="thigh_left_joint"/>
    <motor name="leg_left_joint" joint="leg_left_joint"/>
    <motor name="foot_left_joint" joint="foot_left_joint"/>
  </actuator>
</mujoco>
)";

}  // namespace detail

struct Walker2dSpec {
  static constexpr const char* env_name() { return "walker2d"; }
  static constexpr std::string_view mjcf = detail::walker2d_mjcf;
  static constexpr const char* mjcf_filename = "walker2d.xml";
  static constexpr int nq = 9;
  static constexpr int nv = 9;
  static constexpr int action_dim = 6;
  static constexpr int frame_skip = 4;
  static constexpr double forward_reward_weight = 1.0;
  static constexpr double ctrl_cost_weight = 1e-3;
  static constexpr double healthy_reward = 1.0;
  static constexpr double observed_velocity_limit = 10.0;
  static constexpr double reset_qpos_noise = 5e-3;
  static constexpr double reset_qvel_noise = 5e-3;
  static constexpr VelocityNoise reset_qvel_distribution = VelocityNoise::Uniform;

  static constexpr double healthy_z_min = 0.8;
  static constexpr double healthy_z_max = 2.0;
  static constexpr double healthy_angle_max = 1.0;  // |torso angle| below this

  static bool is_healthy(const Vec<double, nq>& qpos, const Vec<double, nv>& /*qvel*/) {
    const double z = qpos[1], angle = qpos[2];
    return healthy_z_min < z && z < healthy_z_max && -healthy_angle_max < angle && angle < healthy_angle_max;
  }
};

using Walker2d = PlanarLocomotion<Walker2dSpec>;

static_assert(Environment<Walker2d>);
static_assert(ContinuousActions<Walker2d>);
static_assert(Walker2d::obs_dim == 17);

}  // namespace gcrl::env
