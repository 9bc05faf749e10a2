// Gymnasium's HalfCheetah-v4 (= gym's HalfCheetah-v3 defaults, the environment of D4RL's
// halfcheetah-*-v2 datasets and Decision Transformer's evaluation) on MuJoCo 2.2, with the
// project's own MJCF written from the model's published numbers (reference:
// decision_transformer_d4rl_mujoco.md §4, §5.1, §5.4). The shared step, reward and reset
// live in planar_locomotion.hpp.
//
// A planar quadruped cut in half: a torso capsule with a head, a back leg (bthigh, bshin,
// bfoot) and a front leg (fthigh, fshin, ffoot), on root joints rootx, rootz (no ref: qpos[1]
// is the offset from the torso's 0.7 m start height) and rooty, and six motors (that order;
// gears 120, 90, 60, 120, 60, 30; ctrl in [-1, 1]). Every leg joint is a damped spring about
// qpos0 = 0 (stiffness 240 ... 60). 0.01 s Euler steps, frame_skip 5: dt = 0.05 s.
// Observation (17): qpos[1:9], then qvel, not clipped.
// Reward: dx/dt - 0.1 * sum(a^2). It never terminates; only the 1000-step limit ends it.
// Reset: qpos = 0 + U(-0.1, 0.1), qvel = 0.1 * N(0, 1).
//
// Masses: the inertias come from the geoms (inertiafromgeom, density 1000), as MuJoCo 2.2.2
// computes them for capsules, exactly, then settotalmass scales them to 14 kg (torso with
// head 6.250, bthigh 1.544, bshin 1.587, bfoot 1.095, fthigh 1.438, fshin 1.201, ffoot
// 0.885). D4RL's data were generated on MuJoCo 2.0, which approximated a capsule by a
// cylinder of length 2h + r: the same 14 kg, split slightly differently (torso 6.360), so
// these dynamics, like Gymnasium v4's, differ slightly from the ones that produced the data.
// The reference model's <size nstack nuser_geom> only sizes memory and is left out.
#pragma once

#include <limits>
#include <string_view>

#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/planar_locomotion.hpp"

namespace gcrl::env {

namespace detail {

// Limbs are placed in their parent's frame (body offsets; geom centres and their tilt about
// y in radians, capsule half-lengths). Body geoms have conaffinity 0: they collide with the
// floor only.
inline constexpr std::string_view half_cheetah_mjcf = R"(<mujoco model="gcrl_half_cheetah">
  <compiler angle="radian" inertiafromgeom="true" settotalmass="14"/>
  <option timestep="0.01" integrator="Euler" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="0 1 0" limited="true" armature="0.1" damping="0.01" stiffness="8"
           solimplimit="0 0.8 0.03" solreflimit="0.02 1"/>
    <geom type="capsule" contype="1" conaffinity="0" condim="3" friction="0.4 0.1 0.1"
          solref="0.02 1" solimp="0 0.8 0.01" size="0.046" rgba="0.8 0.6 0.4 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
    <default class="root">
      <joint limited="false" armature="0" damping="0" stiffness="0"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="40 40 40" conaffinity="1" rgba="0.8 0.9 0.8 1"/>
    <body name="torso" pos="0 0 0.7">
      <joint name="rootx" class="root" type="slide" axis="1 0 0"/>
      <joint name="rootz" class="root" type="slide" axis="0 0 1"/>
      <joint name="rooty" class="root" type="hinge" axis="0 1 0"/>
      <geom name="torso" fromto="-0.5 0 0 0.5 0 0"/>
      <geom name="head" pos="0.6 0 0.1" axisangle="0 1 0 0.87" size="0.046 0.15"/>
      <body name="bthigh" pos="-0.5 0 0">
        <joint name="bthigh" range="-0.52 1.05" stiffness="240" damping="6"/>
        <geom name="bthigh" pos="0.1 0 -0.13" axisangle="0 1 0 -3.8" size="0.046 0.145"/>
        <body name="bshin" pos="0.16 0 -0.25">
          <joint name="bshin" range="-0.785 0.785" stiffness="180" damping="4.5"/>
          <geom name="bshin" pos="-0.14 0 -0.07" axisangle="0 1 0 -2.03" size="0.046 0.15"/>
          <body name="bfoot" pos="-0.28 0 -0.14">
            <joint name="bfoot" range="-0.4 0.785" stiffness="120" damping="3"/>
            <geom name="bfoot" pos="0.03 0 -0.097" axisangle="0 1 0 -0.27" size="0.046 0.094"/>
          </body>
        </body>
      </body>
      <body name="fthigh" pos="0.5 0 0">
        <joint name="fthigh" range="-1 0.7" stiffness="180" damping="4.5"/>
        <geom name="fthigh" pos="-0.07 0 -0.12" axisangle="0 1 0 0.52" size="0.046 0.133"/>
        <body name="fshin" pos="-0.14 0 -0.24">
          <joint name="fshin" range="-1.2 0.87" stiffness="120" damping="3"/>
          <geom name="fshin" pos="0.065 0 -0.09" axisangle="0 1 0 -0.6" size="0.046 0.106"/>
          <body name="ffoot" pos="0.13 0 -0.18">
            <joint name="ffoot" range="-0.5 0.5" stiffness="60" damping="1.5"/>
            <geom name="ffoot" pos="0.045 0 -0.07" axisangle="0 1 0 -0.6" size="0.046 0.07"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="bthigh" joint="bthigh" gear="120"/>
    <motor name="bshin" joint="bshin" gear="90"/>
    <motor name="bfoot" joint="bfoot" gear="60"/>
    <motor name="fthigh" joint="fthigh" gear="120"/>
    <motor name="fshin" joint="fshin" gear="60"/>
    <motor name="ffoot" joint="ffoot" gear="30"/>
  </actuator>
</mujoco>
)";

}  // namespace detail

struct HalfCheetahSpec {
  static constexpr const char* env_name() { return "halfcheetah"; }
  static constexpr std::string_view mjcf = detail::half_cheetah_mjcf;
  static constexpr const char* mjcf_filename = "half_cheetah.xml";
  static constexpr int nq = 9;
  static constexpr int nv = 9;
  static constexpr int action_dim = 6;
  static constexpr int frame_skip = 5;
  static constexpr double forward_reward_weight = 1.0;
  static constexpr double ctrl_cost_weight = 0.1;
  static constexpr double healthy_reward = 0.0;  // none: the reward is forward - ctrl cost
  static constexpr double observed_velocity_limit = std::numeric_limits<double>::infinity();
  static constexpr double reset_qpos_noise = 0.1;
  static constexpr double reset_qvel_noise = 0.1;
  static constexpr VelocityNoise reset_qvel_distribution = VelocityNoise::Normal;

  // Never terminates, whatever the state (upside down included).
  static bool is_healthy(const Vec<double, nq>& /*qpos*/, const Vec<double, nv>& /*qvel*/) { return true; }
};

using HalfCheetah = PlanarLocomotion<HalfCheetahSpec>;

static_assert(Environment<HalfCheetah>);
static_assert(ContinuousActions<HalfCheetah>);
static_assert(HalfCheetah::obs_dim == 17);

}  // namespace gcrl::env
