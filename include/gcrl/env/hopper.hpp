// Gymnasium's Hopper-v4 (= gym's Hopper-v3 defaults, the environment of D4RL's hopper-*-v2
// datasets and Decision Transformer's evaluation) on MuJoCo 2.2, with the project's own MJCF
// written from the model's published numbers (reference: decision_transformer_d4rl_mujoco.md
// §4, §5.1, §5.2). The shared step, reward and reset live in planar_locomotion.hpp.
//
// A one-legged planar robot: torso, thigh, leg and foot capsules in the x-z plane, on root
// joints rootx (slide x), rootz (slide z, ref 1.25, so qpos[1] is the torso height) and
// rooty (hinge y), and three motors (thigh, leg, foot; gear 200, ctrl in [-1, 1]).
// 0.002 s RK4 steps, frame_skip 4: dt = 0.008 s.
// Observation (11): qpos[1:6] (z, torso angle, thigh, leg, foot), then clip(qvel, -10, 10).
// Reward: dx/dt + 1 - 1e-3 * sum(a^2); the +1 is paid on the terminating step too.
// Healthy iff z > 0.7, -0.2 < torso angle < 0.2 and every one of qpos[2:], qvel (unclipped)
// lies in (-100, 100), all strict; the episode terminates when it is not.
// Reset: qpos = (0, 1.25, 0, 0, 0, 0) + U(-0.005, 0.005), qvel = U(-0.005, 0.005).
//
// Masses: the inertias come from the geoms (inertiafromgeom, density 1000), as MuJoCo 2.2.2
// computes them for capsules, exactly (torso 3.665, thigh 4.058, leg 2.781, foot 5.316;
// 15.820 kg in all). D4RL's data were generated on MuJoCo 2.0, which approximated a capsule
// by a cylinder of length 2h + r (15.265 kg in all), so these dynamics, like Gymnasium v4's,
// differ slightly from the ones that produced the datasets.
#pragma once

#include <cmath>
#include <string_view>

#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/planar_locomotion.hpp"

namespace gcrl::env {

namespace detail {

// All geoms collide (contype = conaffinity = 1, condim 1; the floor has condim 3, so
// foot-floor contacts have friction, max(2.0, 1) = 2.0); MuJoCo skips parent-child pairs.
// The floor keeps MuJoCo's default friction (1, 0.005, 0.0001).
inline constexpr std::string_view hopper_mjcf = R"(<mujoco model="gcrl_hopper">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.002" integrator="RK4" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" limited="true" armature="1" damping="1"/>
    <geom contype="1" conaffinity="1" condim="1" margin="0.001" solref="0.02 1"
          solimp="0.8 0.8 0.01" rgba="0.8 0.6 0.4 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="200"/>
    <default class="root">
      <joint limited="false" armature="0" damping="0" stiffness="0"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="20 20 0.125" condim="3" rgba="0.8 0.9 0.8 1"/>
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
            <geom name="foot" type="capsule" fromto="-0.13 0 0 0.26 0 0" size="0.06" friction="2.0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="thigh_joint" joint="thigh_joint"/>
    <motor name="leg_joint" joint="leg_joint"/>
    <motor name="foot_joint" joint="foot_joint"/>
  </actuator>
</mujoco>
)";

}  // namespace detail

struct HopperSpec {
  static constexpr const char* env_name() { return "hopper"; }
  static constexpr std::string_view mjcf = detail::hopper_mjcf;
  static constexpr const char* mjcf_filename = "hopper.xml";
  static constexpr int nq = 6;
  static constexpr int nv = 6;
  static constexpr int action_dim = 3;
  static constexpr int frame_skip = 4;
  static constexpr double forward_reward_weight = 1.0;
  static constexpr double ctrl_cost_weight = 1e-3;
  static constexpr double healthy_reward = 1.0;
  static constexpr double observed_velocity_limit = 10.0;
  static constexpr double reset_qpos_noise = 5e-3;
  static constexpr double reset_qvel_noise = 5e-3;
  static constexpr VelocityNoise reset_qvel_distribution = VelocityNoise::Uniform;

  static constexpr double healthy_z_min = 0.7;
  static constexpr double healthy_angle_max = 0.2;  // |torso angle| below this
  static constexpr double healthy_state_max = 100.0;  // |qpos[2:]|, |qvel| below this

  static bool is_healthy(const Vec<double, nq>& qpos, const Vec<double, nv>& qvel) {
    const double z = qpos[1], angle = qpos[2];
    bool state_in_range = true;
    for (int i = 2; i < nq; ++i) state_in_range = state_in_range && std::abs(qpos[i]) < healthy_state_max;
    for (int i = 0; i < nv; ++i) state_in_range = state_in_range && std::abs(qvel[i]) < healthy_state_max;
    return state_in_range && z > healthy_z_min && -healthy_angle_max < angle && angle < healthy_angle_max;
  }
};

using Hopper = PlanarLocomotion<HopperSpec>;

static_assert(Environment<Hopper>);
static_assert(ContinuousActions<Hopper>);
static_assert(Hopper::obs_dim == 11);

}  // namespace gcrl::env
