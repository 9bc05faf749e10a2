// Physics facts, reward and observation formulas, health rules, truncation, reset noise and
// determinism of the MuJoCo locomotion tasks (Hopper, Walker2d, HalfCheetah; Gymnasium v4).
// Expected numbers are the reference's (decision_transformer_d4rl_mujoco.md §4, §5), written
// out here as literals rather than read back from the environments' own constants.
#include <doctest/doctest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <numbers>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/half_cheetah.hpp"
#include "gcrl/env/hopper.hpp"
#include "gcrl/env/walker2d.hpp"

namespace {

using gcrl::Rng;
using gcrl::env::HalfCheetah;
using gcrl::env::Hopper;
using gcrl::env::Walker2d;

constexpr double degree = std::numbers::pi / 180.0;
constexpr double infinity = std::numeric_limits<double>::infinity();

// The reference's numbers for each task.
template <class Env>
struct Expected;

template <>
struct Expected<Hopper> {
  static constexpr const char* name = "hopper";
  static constexpr int nq = 6, nv = 6, nu = 3, obs_dim = 11;
  static constexpr double timestep = 0.002, dt = 0.008;
  static constexpr int integrator = mjINT_RK4;
  static constexpr double torso_height = 1.25;  // torso body origin at qpos0
  static constexpr double ctrl_weight = 1e-3, healthy_reward = 1.0, velocity_clip = 10.0;
  static constexpr double qpos_noise = 0.005, qvel_noise = 0.005;
  static constexpr bool normal_qvel = false;
  static constexpr std::array<double, 6> qpos0 = {0, 1.25, 0, 0, 0, 0};
};

template <>
struct Expected<Walker2d> {
  static constexpr const char* name = "walker2d";
  static constexpr int nq = 9, nv = 9, nu = 6, obs_dim = 17;
  static constexpr double timestep = 0.002, dt = 0.008;
  static constexpr int integrator = mjINT_RK4;
  static constexpr double torso_height = 1.25;  // torso body origin at qpos0
  static constexpr double ctrl_weight = 1e-3, healthy_reward = 1.0, velocity_clip = 10.0;
  static constexpr double qpos_noise = 0.005, qvel_noise = 0.005;
  static constexpr bool normal_qvel = false;
  static constexpr std::array<double, 9> qpos0 = {0, 1.25, 0, 0, 0, 0, 0, 0, 0};
};

template <>
struct Expected<HalfCheetah> {
  static constexpr const char* name = "halfcheetah";
  static constexpr int nq = 9, nv = 9, nu = 6, obs_dim = 17;
  static constexpr double timestep = 0.01, dt = 0.05;
  static constexpr int integrator = mjINT_EULER;
  static constexpr double torso_height = 0.7;
  static constexpr double ctrl_weight = 0.1, healthy_reward = 0.0, velocity_clip = infinity;
  static constexpr double qpos_noise = 0.1, qvel_noise = 0.1;  // qvel: standard deviation
  static constexpr bool normal_qvel = true;
  static constexpr std::array<double, 9> qpos0 = {0, 0, 0, 0, 0, 0, 0, 0, 0};
};

struct BodyMass {
  const char* body;
  double mass;
};

double body_mass(const mjModel* m, const char* body) {
  const int id = mj_name2id(m, mjOBJ_BODY, body);
  REQUIRE(id >= 0);
  return m->body_mass[id];
}

double total_mass(const mjModel* m) {
  double total = 0.0;
  for (int b = 0; b < m->nbody; ++b) total += m->body_mass[b];
  return total;
}

int joint_id(const mjModel* m, const char* joint) {
  const int id = mj_name2id(m, mjOBJ_JOINT, joint);
  REQUIRE(id >= 0);
  return id;
}

void check_range(const mjModel* m, const char* joint, double low, double high) {
  CAPTURE(joint);
  const int j = joint_id(m, joint);
  CHECK(m->jnt_limited[j] == 1);
  CHECK(m->jnt_range[2 * j] == doctest::Approx(low).epsilon(1e-12));
  CHECK(m->jnt_range[2 * j + 1] == doctest::Approx(high).epsilon(1e-12));
}

// Unit control on actuator k alone: the generalised force on its joint's dof is the gear,
// every other dof gets nothing.
template <class Env>
void check_gears(Env& env, const std::vector<std::string>& joints, const std::vector<double>& gears) {
  const mjModel* m = env.model();
  mjData* d = env.data();
  REQUIRE(static_cast<int>(joints.size()) == m->nu);
  for (int k = 0; k < m->nu; ++k) {
    CAPTURE(k);
    CHECK(m->actuator_trntype[k] == mjTRN_JOINT);
    CHECK(m->actuator_ctrllimited[k] == 1);
    CHECK(m->actuator_ctrlrange[2 * k] == -1.0);
    CHECK(m->actuator_ctrlrange[2 * k + 1] == 1.0);
    const int joint = m->actuator_trnid[2 * k];
    CHECK(std::string(mj_id2name(m, mjOBJ_JOINT, joint)) == joints[static_cast<std::size_t>(k)]);
    mj_resetData(m, d);
    d->ctrl[k] = 1.0;
    mj_forward(m, d);
    for (int dof = 0; dof < m->nv; ++dof) {
      CAPTURE(dof);
      const double expected = dof == m->jnt_dofadr[joint] ? gears[static_cast<std::size_t>(k)] : 0.0;
      CHECK(d->qfrc_actuator[dof] == doctest::Approx(expected));
    }
  }
  mj_resetData(m, d);
  mj_forward(m, d);
}

// The root joints: slide x, slide z, hinge y; no limit, armature, damping or stiffness.
void check_root_joints(const mjModel* m) {
  const std::array<const char*, 3> names = {"rootx", "rootz", "rooty"};
  const std::array<int, 3> types = {mjJNT_SLIDE, mjJNT_SLIDE, mjJNT_HINGE};
  const std::array<std::array<double, 3>, 3> axes = {{{1, 0, 0}, {0, 0, 1}, {0, 1, 0}}};
  for (int r = 0; r < 3; ++r) {
    CAPTURE(names[static_cast<std::size_t>(r)]);
    const int j = joint_id(m, names[static_cast<std::size_t>(r)]);
    CHECK(j == r);  // qpos[0] = x, qpos[1] = z, qpos[2] = torso angle
    CHECK(m->jnt_type[j] == types[static_cast<std::size_t>(r)]);
    for (int a = 0; a < 3; ++a) CHECK(m->jnt_axis[3 * j + a] == axes[static_cast<std::size_t>(r)][static_cast<std::size_t>(a)]);
    CHECK(m->jnt_limited[j] == 0);
    CHECK(m->dof_armature[j] == 0.0);
    CHECK(m->dof_damping[j] == 0.0);
    CHECK(m->jnt_stiffness[j] == 0.0);
  }
}

// Lowest point of every capsule of the robot (geoms after the floor).
double lowest_point(const mjModel* m, const mjData* d) {
  double lowest = infinity;
  for (int g = 1; g < m->ngeom; ++g) {
    REQUIRE(m->geom_type[g] == mjGEOM_CAPSULE);
    const double z = d->geom_xpos[3 * g + 2], axis_z = d->geom_xmat[9 * g + 8];
    const double radius = m->geom_size[3 * g], half_length = m->geom_size[3 * g + 1];
    lowest = std::min(lowest, z - std::abs(axis_z) * half_length - radius);
  }
  return lowest;
}

bool mujoco_warned(const mjData* d) {
  for (int i = 0; i < mjNWARNING; ++i) {
    if (d->warning[i].number != 0) return true;
  }
  return false;
}

template <class Env>
typename Env::Action random_action(Rng& rng, double bound = 1.0) {
  typename Env::Action action;
  for (int i = 0; i < Env::action_dim; ++i) action[i] = rng.uniform(-bound, bound);
  return action;
}

template <class Env>
typename Env::Observation expected_observation(const typename Env::Qpos& qpos, const typename Env::Qvel& qvel) {
  constexpr double clip = Expected<Env>::velocity_clip;
  typename Env::Observation obs;
  obs << qpos.tail(Env::nq - 1), qvel.cwiseMax(-clip).cwiseMin(clip);
  return obs;
}

// The state a test puts an environment in: qpos0 with some entries replaced.
template <class Env>
typename Env::Qpos qpos0_with(std::initializer_list<std::pair<int, double>> entries) {
  typename Env::Qpos qpos;
  for (int i = 0; i < Env::nq; ++i) qpos[i] = Expected<Env>::qpos0[static_cast<std::size_t>(i)];
  for (const auto& [index, value] : entries) qpos[index] = value;
  return qpos;
}

// Steps once with zero action from (qpos, qvel) and says whether it terminated; the state is
// required airborne (no contact) so that the step moves it by a fraction of a millimetre.
template <class Env>
bool terminates_from(const typename Env::Qpos& qpos, const typename Env::Qvel& qvel) {
  Env env;
  env.set_state(qpos, qvel);
  CHECK(env.data()->ncon == 0);
  CHECK(lowest_point(env.model(), env.data()) > 0.002);
  return env.step(Env::Action::Zero()).terminated;
}

// One step as a flat record: observation, reward, flags, then qpos and qvel.
using Transition = std::vector<double>;

template <class Vector>
void append(Transition& record, const Vector& values) {
  for (Eigen::Index i = 0; i < values.size(); ++i) record.push_back(values[i]);
}

template <class Env>
std::vector<Transition> random_rollout(Env& env, Rng& rng, int episodes, int max_steps) {
  std::vector<Transition> trajectory;
  for (int e = 0; e < episodes; ++e) {
    Transition start;
    append(start, env.reset(rng));
    trajectory.push_back(start);
    for (int t = 0; t < max_steps; ++t) {
      const auto result = env.step(random_action<Env>(rng));
      Transition transition;
      append(transition, result.observation);
      transition.push_back(result.reward);
      transition.push_back(result.terminated ? 1.0 : 0.0);
      transition.push_back(result.truncated ? 1.0 : 0.0);
      append(transition, env.qpos());
      append(transition, env.qvel());
      trajectory.push_back(transition);
      if (result.terminated || result.truncated) break;
    }
  }
  return trajectory;
}

}  // namespace

TEST_CASE_TEMPLATE("locomotion: concepts, names, dimensions and the shared model", Env, Hopper, Walker2d,
                   HalfCheetah) {
  using E = Expected<Env>;
  static_assert(gcrl::env::Environment<Env>);
  static_assert(gcrl::env::ContinuousActions<Env>);
  static_assert(Env::nq == E::nq && Env::nv == E::nv && Env::action_dim == E::nu);
  static_assert(Env::obs_dim == E::obs_dim);
  static_assert(Env::action_low == -1.0 && Env::action_high == 1.0);
  static_assert(Env::max_episode_steps == 1000);
  static_assert(std::is_same_v<typename Env::Observation, gcrl::Vec<double, E::obs_dim>>);
  Env a, b;
  CHECK(std::string(a.name()) == E::name);
  CHECK(a.model() == b.model());  // one mjModel per task
  CHECK(a.data() != b.data());    // one mjData per instance
  const mjModel* m = a.model();
  CHECK(m->nq == E::nq);
  CHECK(m->nv == E::nv);
  CHECK(m->nu == E::nu);
  CHECK(m->opt.timestep == E::timestep);
  CHECK(m->opt.integrator == E::integrator);
  CHECK(m->opt.gravity[0] == 0.0);
  CHECK(m->opt.gravity[1] == 0.0);
  CHECK(m->opt.gravity[2] == -9.81);
  CHECK(a.dt() == doctest::Approx(E::dt).epsilon(1e-15));
  CHECK(a.dt() == m->opt.timestep * Env::frame_skip);
  for (int i = 0; i < E::nq; ++i) CHECK(m->qpos0[i] == E::qpos0[static_cast<std::size_t>(i)]);
  check_root_joints(m);
  // A new environment sits at qpos0, at rest, its positions computed.
  CHECK(a.qpos() == Eigen::Map<const typename Env::Qpos>(m->qpos0));
  CHECK(a.qvel().isZero());
  CHECK(a.data()->xpos[3 * mj_name2id(m, mjOBJ_BODY, "torso") + 2] == doctest::Approx(E::torso_height));
  CHECK(a.elapsed_steps() == 0);
}

TEST_CASE("hopper: physics facts of the compiled model") {
  Hopper env;
  const mjModel* m = env.model();
  CHECK(Hopper::frame_skip == 4);
  // MuJoCo 2.2.2's exact capsule masses (density 1000).
  const std::array<BodyMass, 4> masses = {{{"torso", 3.665191}, {"thigh", 4.057891}, {"leg", 2.781357}, {"foot", 5.315575}}};
  for (const auto& [body, mass] : masses) {
    CAPTURE(body);
    CHECK(std::abs(body_mass(m, body) - mass) < 1e-6);
  }
  CHECK(std::abs(total_mass(m) - 15.820013) < 1e-6);
  const int torso = mj_name2id(m, mjOBJ_BODY, "torso");
  CHECK(m->body_inertia[3 * torso] == doctest::Approx(6.9246e-2).epsilon(1e-4));
  CHECK(m->body_inertia[3 * torso + 2] == doctest::Approx(4.4506e-3).epsilon(1e-4));
  // Joint ranges and axes, and the class defaults armature 1, damping 1.
  check_range(m, "thigh_joint", -150 * degree, 0.0);
  check_range(m, "leg_joint", -150 * degree, 0.0);
  check_range(m, "foot_joint", -45 * degree, 45 * degree);
  CHECK(m->jnt_range[2 * joint_id(m, "thigh_joint")] == doctest::Approx(-2.618).epsilon(1e-4));
  CHECK(m->jnt_range[2 * joint_id(m, "foot_joint") + 1] == doctest::Approx(0.7854).epsilon(1e-4));
  for (const char* joint : {"thigh_joint", "leg_joint", "foot_joint"}) {
    CAPTURE(joint);
    const int j = joint_id(m, joint);
    CHECK(m->jnt_axis[3 * j + 1] == -1.0);
    CHECK(m->dof_armature[m->jnt_dofadr[j]] == 1.0);
    CHECK(m->dof_damping[m->jnt_dofadr[j]] == 1.0);
    CHECK(m->jnt_stiffness[j] == 0.0);
  }
  check_gears(env, {"thigh_joint", "leg_joint", "foot_joint"}, {200, 200, 200});
  // Friction: 0.9 on the body, 2.0 on the foot, MuJoCo's default 1 on the floor.
  CHECK(m->geom_friction[3 * mj_name2id(m, mjOBJ_GEOM, "torso")] == 0.9);
  CHECK(m->geom_friction[3 * mj_name2id(m, mjOBJ_GEOM, "leg")] == 0.9);
  CHECK(m->geom_friction[3 * mj_name2id(m, mjOBJ_GEOM, "foot")] == 2.0);
  CHECK(m->geom_friction[3 * mj_name2id(m, mjOBJ_GEOM, "floor")] == 1.0);
  CHECK(m->geom_condim[mj_name2id(m, mjOBJ_GEOM, "foot")] == 1);
  CHECK(m->geom_condim[mj_name2id(m, mjOBJ_GEOM, "floor")] == 3);
  CHECK(m->geom_margin[mj_name2id(m, mjOBJ_GEOM, "foot")] == 0.001);
  // Geometry at qpos0: the torso spans z 1.05..1.45, the foot capsule (-0.13..0.26 at z 0.1,
  // radius 0.06) bottoms at z 0.04, so the hopper starts 4 cm in the air and drops.
  const mjData* d = env.data();
  const int foot = mj_name2id(m, mjOBJ_GEOM, "foot");
  CHECK(d->geom_xpos[3 * foot + 2] == doctest::Approx(0.1));
  CHECK(d->geom_xpos[3 * foot] == doctest::Approx(0.065));
  CHECK(lowest_point(m, d) == doctest::Approx(0.04));
  CHECK(d->ncon == 0);
  // After 0.3 s it stands on the floor, sunk about 3 mm into it (soft contacts: solimp 0.8).
  for (int t = 0; t < 40; ++t) env.step(Hopper::Action::Zero());
  CHECK(env.data()->ncon > 0);
  CHECK(lowest_point(m, env.data()) < 0.0);
  CHECK(lowest_point(m, env.data()) > -0.005);
  CHECK(env.qpos()[1] == doctest::Approx(1.25 - 0.04).epsilon(0.005));
}

TEST_CASE("walker2d: physics facts of the compiled model") {
  Walker2d env;
  const mjModel* m = env.model();
  CHECK(Walker2d::frame_skip == 4);
  const std::array<BodyMass, 7> masses = {{{"torso", 3.665191},
                                           {"thigh", 4.057891},
                                           {"leg", 2.781357},
                                           {"foot", 3.166725},
                                           {"thigh_left", 4.057891},
                                           {"leg_left", 2.781357},
                                           {"foot_left", 3.166725}}};
  for (const auto& [body, mass] : masses) {
    CAPTURE(body);
    CHECK(std::abs(body_mass(m, body) - mass) < 1e-6);
  }
  CHECK(std::abs(total_mass(m) - 23.677137) < 1e-6);
  const int foot_body = mj_name2id(m, mjOBJ_BODY, "foot");
  CHECK(m->body_inertia[3 * foot_body] == doctest::Approx(2.3998e-2).epsilon(1e-4));
  CHECK(m->body_inertia[3 * foot_body + 2] == doctest::Approx(5.3744e-3).epsilon(1e-4));
  for (const char* side : {"", "_left"}) {
    const std::string thigh = std::string("thigh") + side + "_joint", leg = std::string("leg") + side + "_joint",
                      foot = std::string("foot") + side + "_joint";
    check_range(m, thigh.c_str(), -150 * degree, 0.0);
    check_range(m, leg.c_str(), -150 * degree, 0.0);
    check_range(m, foot.c_str(), -45 * degree, 45 * degree);
    for (const std::string& joint : {thigh, leg, foot}) {
      CAPTURE(joint);
      const int j = joint_id(m, joint.c_str());
      CHECK(m->jnt_axis[3 * j + 1] == -1.0);
      CHECK(m->dof_armature[m->jnt_dofadr[j]] == 0.01);
      CHECK(m->dof_damping[m->jnt_dofadr[j]] == 0.1);
    }
  }
  check_gears(env, {"thigh_joint", "leg_joint", "foot_joint", "thigh_left_joint", "leg_left_joint", "foot_left_joint"},
              {100, 100, 100, 100, 100, 100});
  // v2-v4 feet: right 0.9, left 1.9; floor 0.7; only the floor has conaffinity.
  CHECK(m->geom_friction[3 * mj_name2id(m, mjOBJ_GEOM, "foot")] == 0.9);
  CHECK(m->geom_friction[3 * mj_name2id(m, mjOBJ_GEOM, "foot_left")] == 1.9);
  CHECK(m->geom_friction[3 * mj_name2id(m, mjOBJ_GEOM, "floor")] == 0.7);
  for (int g = 0; g < m->ngeom; ++g) {
    CHECK(m->geom_contype[g] == 1);
    CHECK(m->geom_conaffinity[g] == (g == 0 ? 1 : 0));
    CHECK(m->geom_condim[g] == 3);
  }
  // At qpos0 the two legs coincide; each foot spans x 0..0.2 at z 0.1.
  const mjData* d = env.data();
  for (const char* part : {"thigh", "leg", "foot"}) {
    CAPTURE(part);
    const int right = mj_name2id(m, mjOBJ_GEOM, part);
    const int left = mj_name2id(m, mjOBJ_GEOM, (std::string(part) + "_left").c_str());
    for (int a = 0; a < 3; ++a) CHECK(d->geom_xpos[3 * right + a] == d->geom_xpos[3 * left + a]);
  }
  const int foot = mj_name2id(m, mjOBJ_GEOM, "foot");
  CHECK(d->geom_xpos[3 * foot] == doctest::Approx(0.1));
  CHECK(d->geom_xpos[3 * foot + 2] == doctest::Approx(0.1));
  CHECK(lowest_point(m, d) == doctest::Approx(0.04));
}

TEST_CASE("halfcheetah: physics facts of the compiled model") {
  HalfCheetah env;
  const mjModel* m = env.model();
  CHECK(HalfCheetah::frame_skip == 5);
  // Exact capsule masses scaled by settotalmass to 14 kg.
  const std::array<BodyMass, 7> masses = {{{"torso", 6.250209},
                                           {"bthigh", 1.543515},
                                           {"bshin", 1.587448},
                                           {"bfoot", 1.095397},
                                           {"fthigh", 1.438075},
                                           {"fshin", 1.200837},
                                           {"ffoot", 0.884519}}};
  for (const auto& [body, mass] : masses) {
    CAPTURE(body);
    CHECK(std::abs(body_mass(m, body) - mass) < 1e-6);
  }
  CHECK(total_mass(m) == doctest::Approx(14.0).epsilon(1e-12));
  const int torso = mj_name2id(m, mjOBJ_BODY, "torso");
  CHECK(m->body_ipos[3 * torso] == doctest::Approx(0.1524).epsilon(1e-3));  // torso and head
  CHECK(m->body_ipos[3 * torso + 2] == doctest::Approx(0.0254).epsilon(1e-3));
  CHECK(m->body_inertia[3 * torso] == doctest::Approx(0.8971).epsilon(1e-3));
  CHECK(m->body_inertia[3 * torso + 1] == doctest::Approx(0.8857).epsilon(1e-3));
  CHECK(m->body_inertia[3 * torso + 2] == doctest::Approx(0.01796).epsilon(1e-3));
  // Leg joints: range, stiffness, damping; armature 0.1; +y axes; limit softness (0, 0.8, 0.03).
  struct Joint {
    const char* name;
    double low, high, stiffness, damping;
  };
  const std::array<Joint, 6> joints = {{{"bthigh", -0.52, 1.05, 240, 6},
                                        {"bshin", -0.785, 0.785, 180, 4.5},
                                        {"bfoot", -0.4, 0.785, 120, 3},
                                        {"fthigh", -1.0, 0.7, 180, 4.5},
                                        {"fshin", -1.2, 0.87, 120, 3},
                                        {"ffoot", -0.5, 0.5, 60, 1.5}}};
  for (const Joint& joint : joints) {
    CAPTURE(joint.name);
    check_range(m, joint.name, joint.low, joint.high);
    const int j = joint_id(m, joint.name);
    CHECK(m->jnt_axis[3 * j + 1] == 1.0);
    CHECK(m->jnt_stiffness[j] == joint.stiffness);
    CHECK(m->dof_damping[m->jnt_dofadr[j]] == joint.damping);
    CHECK(m->dof_armature[m->jnt_dofadr[j]] == 0.1);
    CHECK(m->qpos_spring[m->jnt_qposadr[j]] == 0.0);  // springs pull towards qpos0
    CHECK(m->jnt_solref[mjNREF * j] == 0.02);
    CHECK(m->jnt_solimp[mjNIMP * j + 1] == 0.8);
    CHECK(m->jnt_solimp[mjNIMP * j + 2] == 0.03);
  }
  check_gears(env, {"bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"}, {120, 90, 60, 120, 60, 30});
  for (int g = 0; g < m->ngeom; ++g) {
    CHECK(m->geom_friction[3 * g] == 0.4);
    CHECK(m->geom_conaffinity[g] == (g == 0 ? 1 : 0));
  }
  // Geometry at qpos0 (torso origin at z 0.7): the reference's world-frame capsule ends.
  const mjData* d = env.data();
  const int bfoot = mj_name2id(m, mjOBJ_GEOM, "bfoot"), head = mj_name2id(m, mjOBJ_GEOM, "head");
  CHECK(d->geom_xpos[3 * bfoot] == doctest::Approx((-0.5649 - 0.6151) / 2).epsilon(1e-3));
  CHECK(d->geom_xpos[3 * bfoot + 2] == doctest::Approx((0.1224 + 0.3036) / 2).epsilon(1e-3));
  CHECK(d->geom_xpos[3 * head] == doctest::Approx(0.6));
  CHECK(d->geom_xpos[3 * head + 2] == doctest::Approx(0.8));
  CHECK(lowest_point(m, d) == doctest::Approx(0.1224 - 0.046).epsilon(1e-3));  // the back foot
}

TEST_CASE_TEMPLATE("locomotion: reward terms and observations follow Gymnasium's formulas", Env, Hopper, Walker2d,
                   HalfCheetah) {
  using E = Expected<Env>;
  Env env;
  Rng rng(3);
  env.reset(rng);
  int steps = 0;
  bool clipped_some_action = false;
  for (int t = 0; t < 60; ++t) {
    const auto qpos_before = env.qpos();
    const auto action = random_action<Env>(rng, 1.5);  // some beyond the box: clipped
    const auto result = env.step(action);
    const auto qpos_after = env.qpos();
    const auto qvel_after = env.qvel();
    const auto clipped = action.cwiseMax(-1.0).cwiseMin(1.0);
    clipped_some_action = clipped_some_action || clipped != action;
    CAPTURE(t);
    const double x_velocity = (qpos_after[0] - qpos_before[0]) / E::dt;
    const double ctrl_cost = E::ctrl_weight * clipped.squaredNorm();
    const auto& terms = env.last_reward_terms();
    CHECK(terms.x_position == qpos_after[0]);
    CHECK(terms.x_velocity == doctest::Approx(x_velocity).epsilon(1e-12));
    CHECK(terms.forward_reward == doctest::Approx(x_velocity).epsilon(1e-12));
    CHECK(terms.ctrl_cost == doctest::Approx(ctrl_cost).epsilon(1e-12));
    CHECK(terms.healthy_reward == E::healthy_reward);
    CHECK(result.reward == doctest::Approx(x_velocity + E::healthy_reward - ctrl_cost).epsilon(1e-12));
    CHECK(result.observation == expected_observation<Env>(qpos_after, qvel_after));
    for (int k = 0; k < Env::action_dim; ++k) CHECK(env.data()->ctrl[k] == clipped[k]);
    ++steps;
    if (result.terminated) break;
  }
  CHECK(steps >= 5);
  CHECK(clipped_some_action);

  // An action beyond [-1, 1] acts, and costs, as its clipped value.
  Env original = env;
  Env copy = env;
  typename Env::Action wild = random_action<Env>(rng), tame = wild;
  wild[0] = 3.0;
  tame[0] = 1.0;
  wild[1] = -7.0;
  tame[1] = -1.0;
  const auto wild_result = original.step(wild);
  const auto tame_result = copy.step(tame);
  CHECK(wild_result.observation == tame_result.observation);
  CHECK(wild_result.reward == tame_result.reward);
  CHECK(original.last_reward_terms() == copy.last_reward_terms());
  CHECK(original.last_reward_terms().ctrl_cost == doctest::Approx(E::ctrl_weight * tame.squaredNorm()));
}

TEST_CASE_TEMPLATE("locomotion: observed velocities are clipped to 10 (hopper, walker) or not (cheetah)", Env,
                   Hopper, Walker2d, HalfCheetah) {
  using E = Expected<Env>;
  Env env;
  auto qpos = qpos0_with<Env>({});
  typename Env::Qvel qvel = Env::Qvel::Zero();
  qvel[0] = 30.0;                     // gliding along x (every robot starts above the floor)
  qvel[Env::nv - 1] = -15.0;          // the last joint
  qvel[Env::nv - 2] = 9.5;            // below the limit: unchanged
  env.set_state(qpos, qvel);
  CHECK(env.qvel() == qvel);
  CHECK(env.qpos() == qpos);
  const auto observed = env.observation();
  const double limit = E::velocity_clip;
  CHECK(observed[Env::nq - 1] == std::min(30.0, limit));
  CHECK(observed[Env::obs_dim - 1] == std::max(-15.0, -limit));
  CHECK(observed[Env::obs_dim - 2] == 9.5);
  // After a step the glide goes on at about 30 m/s, observed as 10 or as it is.
  const auto result = env.step(Env::Action::Zero());
  CHECK(env.qvel()[0] > 29.0);
  CHECK(result.observation == expected_observation<Env>(env.qpos(), env.qvel()));
  if (limit < infinity) {
    CHECK(result.observation[Env::nq - 1] == limit);
    CHECK_FALSE(result.terminated);  // health reads raw velocities; 30 is within the hopper's 100
  } else {
    CHECK(result.observation[Env::nq - 1] > 29.0);
  }
}

TEST_CASE("hopper: the health rule's bounds, each on its own") {
  using Q = Hopper::Qpos;
  using V = Hopper::Qvel;
  const Q standing = qpos0_with<Hopper>({});
  const V still = V::Zero();
  CHECK(Hopper::is_healthy(standing, still));
  // z > 0.7, strictly.
  CHECK_FALSE(Hopper::is_healthy(qpos0_with<Hopper>({{1, 0.7}}), still));
  CHECK(Hopper::is_healthy(qpos0_with<Hopper>({{1, 0.7 + 1e-12}}), still));
  CHECK(Hopper::is_healthy(qpos0_with<Hopper>({{1, 50.0}}), still));  // no upper bound
  // -0.2 < angle < 0.2.
  CHECK_FALSE(Hopper::is_healthy(qpos0_with<Hopper>({{2, 0.2}}), still));
  CHECK_FALSE(Hopper::is_healthy(qpos0_with<Hopper>({{2, -0.2}}), still));
  CHECK(Hopper::is_healthy(qpos0_with<Hopper>({{2, 0.199}}), still));
  CHECK(Hopper::is_healthy(qpos0_with<Hopper>({{2, -0.199}}), still));
  // Every element of qpos[2:] and of the unclipped qvel (x and z velocity included) in (-100, 100).
  for (int i = 3; i < Hopper::nq; ++i) {
    CAPTURE(i);
    CHECK_FALSE(Hopper::is_healthy(qpos0_with<Hopper>({{i, 100.0}}), still));
    CHECK_FALSE(Hopper::is_healthy(qpos0_with<Hopper>({{i, -100.0}}), still));
    CHECK(Hopper::is_healthy(qpos0_with<Hopper>({{i, 99.9}}), still));
  }
  CHECK(Hopper::is_healthy(qpos0_with<Hopper>({{0, 1e6}}), still));  // x is not part of it
  for (int i = 0; i < Hopper::nv; ++i) {
    CAPTURE(i);
    V fast = still;
    fast[i] = 100.0;
    CHECK_FALSE(Hopper::is_healthy(standing, fast));
    fast[i] = -100.0;
    CHECK_FALSE(Hopper::is_healthy(standing, fast));
    fast[i] = 99.9;
    CHECK(Hopper::is_healthy(standing, fast));
  }
  V not_a_number = still;
  not_a_number[4] = std::nan("");
  CHECK_FALSE(Hopper::is_healthy(standing, not_a_number));
}

TEST_CASE("hopper: a step outside each healthy bound terminates, and still pays +1") {
  using Q = Hopper::Qpos;
  using V = Hopper::Qvel;
  const V still = V::Zero();
  // Torso tilted past 0.2 rad either way (airborne at the start height).
  CHECK(terminates_from<Hopper>(qpos0_with<Hopper>({{2, 0.25}}), still));
  CHECK(terminates_from<Hopper>(qpos0_with<Hopper>({{2, -0.25}}), still));
  CHECK_FALSE(terminates_from<Hopper>(qpos0_with<Hopper>({{2, 0.15}}), still));
  // Torso below 0.7 m: thigh and leg folded by 1 rad each, so the robot is off the floor.
  const Q folded_low = qpos0_with<Hopper>({{1, 0.65}, {3, -1.0}, {4, -1.0}});
  const Q folded_high = qpos0_with<Hopper>({{1, 0.75}, {3, -1.0}, {4, -1.0}});
  CHECK(terminates_from<Hopper>(folded_low, still));
  CHECK_FALSE(terminates_from<Hopper>(folded_high, still));
  // A velocity beyond 100 (here the x velocity, which the clipped observation would hide).
  V fast = still;
  fast[0] = 120.0;
  CHECK(terminates_from<Hopper>(qpos0_with<Hopper>({}), fast));
  fast[0] = 90.0;
  CHECK_FALSE(terminates_from<Hopper>(qpos0_with<Hopper>({}), fast));

  // The terminating step still pays the healthy reward (v2-v4 semantics).
  Hopper env;
  env.set_state(folded_low, still);
  const double x_before = env.qpos()[0];
  const auto result = env.step(Hopper::Action::Zero());
  CHECK(result.terminated);
  CHECK_FALSE(result.truncated);
  CHECK_FALSE(env.healthy());
  CHECK(env.last_reward_terms().healthy_reward == 1.0);
  CHECK(result.reward == doctest::Approx((env.qpos()[0] - x_before) / 0.008 + 1.0).epsilon(1e-12));
}

TEST_CASE("hopper: with zero action it stands a while, then tips over and terminates") {
  // From qpos0 exactly and from ten noisy resets: the foot sticks out forward (-0.13..0.26),
  // so the hopper is not balanced; it tips backwards past 0.2 rad after about a second.
  std::vector<int> fall_steps;
  for (int seed = -1; seed < 10; ++seed) {
    Hopper env;
    if (seed >= 0) {
      Rng rng(static_cast<std::uint64_t>(seed));
      env.reset(rng);
    }
    int fall_step = 0;
    for (int t = 1; t <= 1000 && fall_step == 0; ++t) {
      if (env.step(Hopper::Action::Zero()).terminated) fall_step = t;
    }
    CAPTURE(seed);
    CHECK(fall_step > 80);   // 0.64 s upright at least
    CHECK(fall_step < 250);  // and down within 2 s
    CHECK(env.qpos()[2] <= -0.2);  // the angle bound, backwards
    CHECK(env.qpos()[1] > 0.7);    // not the height bound
    CHECK_FALSE(mujoco_warned(env.data()));
    fall_steps.push_back(fall_step);
  }
  std::string steps;
  for (int s : fall_steps) steps += " " + std::to_string(s);
  MESSAGE("passive hopper terminates at step (qpos0, then seeds 0..9):" << steps);
}

TEST_CASE("walker2d: the health rule's bounds, each on its own") {
  using V = Walker2d::Qvel;
  const V still = V::Zero();
  CHECK(Walker2d::is_healthy(qpos0_with<Walker2d>({}), still));
  CHECK_FALSE(Walker2d::is_healthy(qpos0_with<Walker2d>({{1, 0.8}}), still));
  CHECK(Walker2d::is_healthy(qpos0_with<Walker2d>({{1, 0.8 + 1e-12}}), still));
  CHECK_FALSE(Walker2d::is_healthy(qpos0_with<Walker2d>({{1, 2.0}}), still));
  CHECK(Walker2d::is_healthy(qpos0_with<Walker2d>({{1, 2.0 - 1e-12}}), still));
  CHECK_FALSE(Walker2d::is_healthy(qpos0_with<Walker2d>({{2, 1.0}}), still));
  CHECK_FALSE(Walker2d::is_healthy(qpos0_with<Walker2d>({{2, -1.0}}), still));
  CHECK(Walker2d::is_healthy(qpos0_with<Walker2d>({{2, 0.999}}), still));
  CHECK(Walker2d::is_healthy(qpos0_with<Walker2d>({{2, -0.999}}), still));
  // No bound on velocities or joint angles (unlike the hopper).
  CHECK(Walker2d::is_healthy(qpos0_with<Walker2d>({{5, 500.0}}), V::Constant(1000.0)));

  // Through step(): above 2 m, tilted past 1 rad, or folded below 0.8 m.
  CHECK(terminates_from<Walker2d>(qpos0_with<Walker2d>({{1, 2.1}}), still));
  CHECK_FALSE(terminates_from<Walker2d>(qpos0_with<Walker2d>({{1, 1.9}}), still));
  CHECK(terminates_from<Walker2d>(qpos0_with<Walker2d>({{2, 1.1}}), still));
  CHECK(terminates_from<Walker2d>(qpos0_with<Walker2d>({{2, -1.1}}), still));
  CHECK_FALSE(terminates_from<Walker2d>(qpos0_with<Walker2d>({{2, 0.9}}), still));
  CHECK(terminates_from<Walker2d>(qpos0_with<Walker2d>({{1, 0.75}, {3, -1.0}, {4, -1.0}, {6, -1.0}, {7, -1.0}}),
                                  still));
  CHECK_FALSE(terminates_from<Walker2d>(
      qpos0_with<Walker2d>({{1, 0.85}, {3, -1.0}, {4, -1.0}, {6, -1.0}, {7, -1.0}}), still));
  // Velocities do not matter.
  V fast = still;
  fast[0] = 500.0;
  CHECK_FALSE(terminates_from<Walker2d>(qpos0_with<Walker2d>({}), fast));
}

TEST_CASE("halfcheetah: never terminates; truncates at exactly step 1000") {
  // Upside down and sunk: still not terminated.
  HalfCheetah flipped;
  flipped.set_state(qpos0_with<HalfCheetah>({{1, -0.3}, {2, std::numbers::pi}}), HalfCheetah::Qvel::Zero());
  CHECK_FALSE(flipped.step(HalfCheetah::Action::Zero()).terminated);
  CHECK(flipped.healthy());

  HalfCheetah env;
  Rng rng(8);
  env.reset(rng);
  int first_truncated = 0, terminations = 0;
  for (int t = 1; t <= 1000; ++t) {
    const auto result = env.step(random_action<HalfCheetah>(rng));
    if (result.terminated) ++terminations;
    if (result.truncated && first_truncated == 0) first_truncated = t;
    CHECK(env.elapsed_steps() == t);
  }
  CHECK(terminations == 0);
  CHECK(first_truncated == 1000);
  CHECK_FALSE(mujoco_warned(env.data()));
  // Stepping on past the limit keeps saying so (as TimeLimit does); set_state does not
  // touch the counter; reset starts it again.
  CHECK(env.step(random_action<HalfCheetah>(rng)).truncated);
  env.set_state(env.qpos(), env.qvel());
  CHECK(env.elapsed_steps() == 1001);
  env.reset(rng);
  CHECK(env.elapsed_steps() == 0);
  CHECK_FALSE(env.step(random_action<HalfCheetah>(rng)).truncated);
}

TEST_CASE_TEMPLATE("locomotion: reset noise has the stated ranges", Env, Hopper, Walker2d, HalfCheetah) {
  using E = Expected<Env>;
  constexpr int resets = 3000;
  Env env;
  Rng rng(17);
  using Qpos = typename Env::Qpos;
  using Qvel = typename Env::Qvel;
  Qpos qpos_sum = Qpos::Zero(), qpos_low = Qpos::Constant(infinity), qpos_high = Qpos::Constant(-infinity);
  Qvel qvel_sum = Qvel::Zero(), qvel_squares = Qvel::Zero();
  Qvel qvel_low = Qvel::Constant(infinity), qvel_high = Qvel::Constant(-infinity);
  const Qpos qpos0 = qpos0_with<Env>({});
  bool observations_match = true;
  for (int r = 0; r < resets; ++r) {
    env.step(Env::Action::Constant(0.5));  // so that reset has something to undo
    const auto obs = env.reset(rng);
    const auto noise = (env.qpos() - qpos0).eval();
    const auto qvel = env.qvel();
    observations_match = observations_match && obs == expected_observation<Env>(env.qpos(), qvel) &&
                         env.elapsed_steps() == 0 && env.data()->time == 0.0;
    qpos_sum += noise;
    qpos_low = qpos_low.cwiseMin(noise);
    qpos_high = qpos_high.cwiseMax(noise);
    qvel_sum += qvel;
    qvel_squares += qvel.cwiseAbs2();
    qvel_low = qvel_low.cwiseMin(qvel);
    qvel_high = qvel_high.cwiseMax(qvel);
  }
  CHECK(observations_match);
  // The draws, in order: qpos (nq uniforms), then qvel; U(-w, w) is -w + 2w * u rounded once.
  {
    Rng draws(23), replay(23);
    env.reset(draws);
    typename Env::Qpos qpos;
    typename Env::Qvel qvel;
    for (int i = 0; i < Env::nq; ++i) qpos[i] = qpos0[i] + std::fma(2 * E::qpos_noise, replay.uniform(), -E::qpos_noise);
    for (int i = 0; i < Env::nv; ++i) {
      qvel[i] = E::normal_qvel ? E::qvel_noise * replay.normal()
                               : std::fma(2 * E::qvel_noise, replay.uniform(), -E::qvel_noise);
    }
    CHECK(env.qpos() == qpos);
    CHECK(env.qvel() == qvel);
    CHECK(draws.state() == replay.state());
  }
  // qpos: qpos0 + U(-n, n) in every coordinate; the mean's std is n / sqrt(3 * resets).
  const double n = E::qpos_noise;
  CHECK(qpos_low.minCoeff() >= -n);
  CHECK(qpos_high.maxCoeff() <= n);
  CHECK(qpos_low.maxCoeff() < -0.99 * n);  // every coordinate reaches both ends
  CHECK(qpos_high.minCoeff() > 0.99 * n);
  CHECK((qpos_sum / resets).cwiseAbs().maxCoeff() < 5 * n / std::sqrt(3.0 * resets));
  const double m = E::qvel_noise;
  const auto qvel_mean = (qvel_sum / resets).eval();
  const auto qvel_std = (qvel_squares / resets - qvel_mean.cwiseAbs2()).cwiseSqrt().eval();
  if constexpr (E::normal_qvel) {
    // qvel: m * N(0, 1); the sample std is within 4 % (its own std is 1.3 %).
    CHECK(qvel_mean.cwiseAbs().maxCoeff() < 5 * m / std::sqrt(1.0 * resets));
    CHECK((qvel_std.array() / m - 1.0).abs().maxCoeff() < 0.04);
    CHECK(qvel_high.minCoeff() > 2.5 * m);  // tails beyond any uniform box of width 2m
    CHECK(qvel_low.maxCoeff() < -2.5 * m);
  } else {
    // qvel: U(-m, m); std m / sqrt(3).
    CHECK(qvel_low.minCoeff() >= -m);
    CHECK(qvel_high.maxCoeff() <= m);
    CHECK(qvel_low.maxCoeff() < -0.99 * m);
    CHECK(qvel_high.minCoeff() > 0.99 * m);
    CHECK(qvel_mean.cwiseAbs().maxCoeff() < 5 * m / std::sqrt(3.0 * resets));
    CHECK((qvel_std.array() / (m / std::sqrt(3.0)) - 1.0).abs().maxCoeff() < 0.04);
  }
}

TEST_CASE_TEMPLATE("locomotion: the same seed gives the same trajectory, bit for bit", Env, Hopper, Walker2d,
                   HalfCheetah) {
  Env a, b, c;
  Rng rng_a(42), rng_b(42), rng_c(43);
  const auto first = random_rollout(a, rng_a, 3, 150);
  CHECK(first.size() > 30);
  CHECK(first == random_rollout(b, rng_b, 3, 150));
  CHECK(first != random_rollout(c, rng_c, 3, 150));
  CHECK_FALSE(mujoco_warned(a.data()));
  // A copy (mj_copyData) continues exactly as the original does.
  Rng rng(5);
  a.reset(rng);
  for (int t = 0; t < 10; ++t) a.step(random_action<Env>(rng));
  Env copy = a;
  for (int t = 0; t < 20; ++t) {
    const auto action = random_action<Env>(rng);
    const auto original_result = a.step(action);
    const auto copy_result = copy.step(action);
    CHECK(original_result.observation == copy_result.observation);
    CHECK(original_result.reward == copy_result.reward);
  }
  CHECK(a.qpos() == copy.qpos());
  CHECK(a.qvel() == copy.qvel());
  CHECK(a.elapsed_steps() == copy.elapsed_steps());
}

TEST_CASE_TEMPLATE("locomotion: set_state restores a recorded state (D4RL's infos/qpos, infos/qvel)", Env,
                   Hopper, Walker2d, HalfCheetah) {
  // A dataset writer stores qpos/qvel before the action; replaying from them reproduces the
  // next observation up to the solver's warm start (solver tolerance), and exactly for a
  // contact-free state.
  Env env;
  Rng rng(9);
  env.reset(rng);
  for (int t = 0; t < 30; ++t) env.step(random_action<Env>(rng));
  const auto qpos = env.qpos();
  const auto qvel = env.qvel();
  const auto action = random_action<Env>(rng);
  const auto recorded = env.step(action);
  Env replay;
  replay.set_state(qpos, qvel);
  CHECK(replay.qpos() == qpos);
  CHECK(replay.qvel() == qvel);
  CHECK(replay.observation() == expected_observation<Env>(qpos, qvel));
  const auto replayed = replay.step(action);
  CHECK((replayed.observation - recorded.observation).cwiseAbs().maxCoeff() < 1e-6);
  CHECK(replayed.reward == doctest::Approx(recorded.reward).epsilon(1e-6));
  // In the air nothing depends on the warm start: bit for bit.
  typename Env::Qvel up = Env::Qvel::Zero();
  up[1] = 1.0;
  Env flying, flying_again;
  flying.set_state(qpos0_with<Env>({}), up);
  flying_again.step(random_action<Env>(rng));
  flying_again.set_state(qpos0_with<Env>({}), up);
  CHECK(flying.data()->ncon == 0);
  CHECK(flying.step(action).observation == flying_again.step(action).observation);
}
