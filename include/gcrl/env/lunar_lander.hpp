// Gymnasium's LunarLander-v3 (discrete and continuous) on Box2D 2.4.1.
//
// A lander (a six-sided polygon, density 5) with two legs on motorised revolute joints starts
// at the top centre of a 20 m x 13.3 m world, gets a random push of up to ±1000 N on each
// axis for its first step, and must land on the helipad between x = 8 m and 12 m. Each step
// fires the main engine (13 N·s per metre of nozzle offset, throttle 50-100 % when continuous)
// and/or one side engine (0.6), both with random dispersion of the application point, then
// advances the world by 1/50 s with 180 velocity and 60 position iterations.
//
// Observation (8): position relative to the pad, scaled velocity, angle, scaled angular
// velocity, and the two legs' ground-contact flags (index 6 is legs[0], the +x leg).
// Reward: the change of the shaping -100 |p| - 100 |v| - 100 |θ| + 10 (contacts), minus
// 0.30 per step of full main engine and 0.03 of side engine. An episode terminates with
// -100 when the lander's body touches the ground or |x| leaves the screen, and with +100
// when the lander comes to rest (Box2D puts it to sleep); the second test wins if both hold.
// The registered TimeLimit of 1000 steps is folded in: `truncated` is set at step 1000.
//
// Everything follows the Gymnasium source as restated in reference/box2d_envs.md §1, with the
// pybox2d 2.3 -> Box2D 2.4.1 mapping of §4 (two-sided edges, half-extent boxes). Quirks kept on
// purpose: the side-engine point uses 17 px for x but 14 px for y, the legs are created with
// their anchors 0.6 m apart and outside their joint limits (the hidden reset step snaps them),
// the lander's body touching the ground is a crash however gentle, and a leg's contact flag is
// a boolean cleared by any EndContact. Trajectories match Gymnasium's statistically, not bit
// for bit (Box2D 2.4 rewrote the joint-limit solver and the edge collider; the RNG differs).
//
// Randomness: reset(rng) splits an independent stream off `rng`; terrain, the initial push, the
// wind phases and every step's engine dispersion are drawn from it, so the same seed gives the
// same trajectory. Each reset builds a fresh b2World (as v3 does), so no solver state leaks
// between episodes. The environment is movable but not copyable: a Box2D world cannot be copied.
#pragma once

#include <box2d/box2d.h>

#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>
#include <cstdint>
#include <memory>
#include <numbers>
#include <optional>
#include <string>

#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"

namespace gcrl::env {

enum class LanderActions { Discrete, Continuous };

// Random: Gymnasium's terrain, 11 chunks of random height with a flat pad in the middle.
// Flat: GCSL's variant, every chunk at the pad height (reference §2.1).
enum class LanderTerrain { Random, Flat };

// Gymnasium's constructor arguments (continuous is the template parameter instead).
struct LunarLanderConfig {
  double gravity = -10.0;
  bool enable_wind = false;
  double wind_power = 15.0;       // Gymnasium warns outside [0, 20]
  double turbulence_power = 1.5;  // Gymnasium warns outside [0, 2]

  void validate() const {
    // Gymnasium asserts -12 < gravity < 0; the wind values only need to be numbers.
    if (!(gravity > -12.0 && gravity < 0.0))
      throw Error("invalid LunarLander config: gravity must lie in (-12, 0), got " + std::to_string(gravity));
    if (!std::isfinite(wind_power) || !std::isfinite(turbulence_power))
      throw Error("invalid LunarLander config: wind_power and turbulence_power must be finite");
  }
};

// The physical constants, in metres (Gymnasium's pixel values divided by scale = 30).
struct LunarLanderPhysics {
  static constexpr double fps = 50.0;
  static constexpr double time_step = 1.0 / fps;
  static constexpr int velocity_iterations = 6 * 30;
  static constexpr int position_iterations = 2 * 30;
  static constexpr double scale = 30.0;                // pixels per metre
  static constexpr double main_engine_power = 13.0;
  static constexpr double side_engine_power = 0.6;
  static constexpr double initial_random = 1000.0;     // N, for one step
  static constexpr double world_width = 600.0 / scale;   // 20 m
  static constexpr double world_height = 400.0 / scale;  // 13.33 m
  static constexpr double helipad_y = world_height / 4;
  static constexpr int chunks = 11;
  static constexpr double lander_density = 5.0;
  static constexpr double leg_density = 1.0;
  static constexpr double leg_away = 20.0 / scale;
  static constexpr double leg_down = 18.0 / scale;
  static constexpr double leg_half_width = 2.0 / scale;   // LEG_W, a half-extent
  static constexpr double leg_half_height = 8.0 / scale;  // LEG_H, a half-extent
  static constexpr double leg_spring_torque = 40.0;
  static constexpr double leg_motor_speed = 0.3;
  static constexpr double side_engine_height = 14.0 / scale;
  static constexpr double side_engine_x = 17.0 / scale;   // the x part of the side point (the 17/14 quirk)
  static constexpr double side_engine_away = 12.0 / scale;
  static constexpr double main_engine_y_location = 4.0 / scale;
  static constexpr std::array<std::array<double, 2>, 6> lander_polygon = {
      {{-14.0 / scale, 17.0 / scale}, {-17.0 / scale, 0.0}, {-17.0 / scale, -10.0 / scale},
       {17.0 / scale, -10.0 / scale}, {17.0 / scale, 0.0}, {14.0 / scale, 17.0 / scale}}};
  static constexpr std::uint16_t ground_category = 0x0001;
  static constexpr std::uint16_t lander_category = 0x0010;
  static constexpr std::uint16_t leg_category = 0x0020;
};

namespace detail {

inline b2Vec2 box2d_vector(double x, double y) { return b2Vec2(static_cast<float>(x), static_cast<float>(y)); }

// Gymnasium's ContactDetector. Lander and legs collide only with the ground (mask 0x0001),
// so any contact of theirs is a ground contact.
class LanderContactListener final : public b2ContactListener {
 public:
  b2Body* lander = nullptr;
  std::array<b2Body*, 2> legs{};
  bool game_over = false;
  std::array<bool, 2> leg_contact{};

  void BeginContact(b2Contact* contact) override {
    const b2Body* a = contact->GetFixtureA()->GetBody();
    const b2Body* b = contact->GetFixtureB()->GetBody();
    if (a == lander || b == lander) game_over = true;
    for (int k = 0; k < 2; ++k)
      if (a == legs[k] || b == legs[k]) leg_contact[k] = true;
  }
  void EndContact(b2Contact* contact) override {
    const b2Body* a = contact->GetFixtureA()->GetBody();
    const b2Body* b = contact->GetFixtureB()->GetBody();
    for (int k = 0; k < 2; ++k)
      if (a == legs[k] || b == legs[k]) leg_contact[k] = false;
  }
};

// One episode's world. The listener is declared first so it outlives the world that calls it;
// on the heap so that moving the environment leaves Box2D's pointers valid.
struct LanderWorld {
  explicit LanderWorld(double gravity) : world(b2Vec2(0.0f, static_cast<float>(gravity))) {
    world.SetContactListener(&contacts);
  }
  LanderContactListener contacts;
  b2World world;
  b2Body* ground = nullptr;
  b2Body* lander = nullptr;
  std::array<b2Body*, 2> legs{};
  std::array<b2RevoluteJoint*, 2> leg_joints{};
};

// The discrete / continuous halves of the action space.
template <LanderActions A>
struct LanderActionSpace;

template <>
struct LanderActionSpace<LanderActions::Discrete> {
  static constexpr int num_actions = 4;  // 0 no-op, 1 left engine, 2 main engine, 3 right engine
  using Action = int;
};

template <>
struct LanderActionSpace<LanderActions::Continuous> {
  static constexpr int action_dim = 2;  // (main throttle, side throttle)
  static constexpr double action_low = -1.0;
  static constexpr double action_high = 1.0;
  using Action = Vec<double, 2>;
};

}  // namespace detail

template <LanderActions A = LanderActions::Discrete, LanderTerrain T = LanderTerrain::Random>
class LunarLander : public LunarLanderPhysics, public detail::LanderActionSpace<A> {
 public:
  static constexpr int obs_dim = 8;
  static constexpr int max_episode_steps = 1000;  // Gymnasium's registered TimeLimit
  static constexpr LanderActions actions = A;
  static constexpr LanderTerrain terrain = T;
  static constexpr bool continuous = A == LanderActions::Continuous;

  using Observation = Vec<double, obs_dim>;
  using Action = typename detail::LanderActionSpace<A>::Action;

  // The engine throttles an action asks for (0 when an engine stays off).
  struct Throttle {
    double main = 0.0;       // 0, or in [0.5, 1]
    int side_direction = 0;  // -1 left engine, +1 right engine, 0 none
    double side = 0.0;       // 0, or in [0.5, 1]
  };

  explicit LunarLander(const LunarLanderConfig& config = {}) : config_(config) { config_.validate(); }

  static constexpr const char* env_name() {
    return continuous ? "lunar-lander-continuous" : "lunar-lander";
  }
  const char* name() const { return env_name(); }

  // Builds a fresh world and returns the observation of the hidden no-op step, as Gymnasium does.
  Observation reset(Rng& rng) {
    rng_ = rng.split();
    build_world();
    previous_shaping_.reset();
    const Observation observation = step(noop()).observation;
    elapsed_steps_ = 0;  // the hidden step is not the agent's
    return observation;
  }

  StepResult<Observation> step(const Action& action) {
    assert(world_ && "LunarLander::step before reset");
    b2Body* lander = world_->lander;
    if (config_.enable_wind && !world_->contacts.leg_contact[0] && !world_->contacts.leg_contact[1]) {
      lander->ApplyForceToCenter(b2Vec2(static_cast<float>(wind_wave(wind_index_++) * config_.wind_power), 0.0f),
                                 true);
      lander->ApplyTorque(static_cast<float>(wind_wave(torque_index_++) * config_.turbulence_power), true);
    }
    const Throttle throttle = throttle_of(action);
    fire_engines(throttle);
    world_->world.Step(static_cast<float>(time_step), velocity_iterations, position_iterations);

    StepResult<Observation> result;
    result.observation = observation();
    const Observation& s = result.observation;
    const double current_shaping = shaping(s);
    if (previous_shaping_) result.reward = current_shaping - *previous_shaping_;
    previous_shaping_ = current_shaping;
    result.reward -= 0.30 * throttle.main + 0.03 * throttle.side;  // fuel
    if (world_->contacts.game_over || std::abs(s[0]) >= 1.0) {
      result.terminated = true;
      result.reward = -100.0;
    }
    if (!lander->IsAwake()) {  // checked second, so coming to rest wins over a crash
      result.terminated = true;
      result.reward = +100.0;
    }
    ++elapsed_steps_;
    result.truncated = elapsed_steps_ >= max_episode_steps;
    return result;
  }

  // Gymnasium's shaping potential of an observation; the reward is its change plus fuel costs.
  static double shaping(const Observation& s) {
    return -100.0 * std::hypot(s[0], s[1]) - 100.0 * std::hypot(s[2], s[3]) - 100.0 * std::abs(s[4]) +
           10.0 * s[6] + 10.0 * s[7];
  }

  // Continuous actions are clipped to [-1, 1]; the main engine runs at (a0 + 1) / 2 when
  // a0 > 0, a side engine at |a1| when |a1| > 0.5 (clipped to [0.5, 1]).
  static Throttle throttle_of(const Action& action) {
    Throttle throttle;
    if constexpr (continuous) {
      assert(action.allFinite());
      const double main = std::clamp(action[0], -1.0, 1.0);
      const double side = std::clamp(action[1], -1.0, 1.0);
      if (main > 0.0) throttle.main = (main + 1.0) * 0.5;
      if (std::abs(side) > 0.5) {
        throttle.side_direction = side > 0.0 ? 1 : -1;
        throttle.side = std::clamp(std::abs(side), 0.5, 1.0);
      }
    } else {
      assert(action >= 0 && action < 4 && "LunarLander: discrete actions are 0..3");
      if (action == 2) throttle.main = 1.0;
      if (action == 1 || action == 3) {
        throttle.side_direction = action - 2;
        throttle.side = 1.0;
      }
    }
    return throttle;
  }

  static Action noop() {
    if constexpr (continuous) return Action::Zero();
    else return 0;
  }

  Observation observation() const {
    assert(world_);
    const b2Body* lander = world_->lander;
    const b2Vec2 position = lander->GetPosition();  // the body origin, not the centre of mass
    const b2Vec2 velocity = lander->GetLinearVelocity();
    Observation s;
    s[0] = (position.x - world_width / 2) / (world_width / 2);
    s[1] = (position.y - (helipad_y + leg_down)) / (world_height / 2);
    s[2] = velocity.x * (world_width / 2) / fps;
    s[3] = velocity.y * (world_height / 2) / fps;
    s[4] = lander->GetAngle();
    s[5] = 20.0 * lander->GetAngularVelocity() / fps;
    s[6] = world_->contacts.leg_contact[0] ? 1.0 : 0.0;
    s[7] = world_->contacts.leg_contact[1] ? 1.0 : 0.0;
    return s;
  }

  // Steps since reset (the hidden reset step excluded).
  int elapsed_steps() const { return elapsed_steps_; }
  bool game_over() const { return world_ && world_->contacts.game_over; }
  bool leg_contact(int leg) const { return world_ && world_->contacts.leg_contact[std::size_t(leg)]; }
  const LunarLanderConfig& config() const { return config_; }

  // The terrain's 11 vertices (x, y) in metres; the pad is between vertices 4 and 6.
  const std::array<double, chunks>& terrain_x() const { return terrain_x_; }
  const std::array<double, chunks>& terrain_y() const { return terrain_y_; }
  static constexpr double helipad_x1 = world_width / (chunks - 1) * (chunks / 2 - 1);  // 8 m
  static constexpr double helipad_x2 = world_width / (chunks - 1) * (chunks / 2 + 1);  // 12 m

  // Direct access for tests, benchmarks and rendering (null before the first reset).
  b2World* world() { return world_ ? &world_->world : nullptr; }
  const b2World* world() const { return world_ ? &world_->world : nullptr; }
  b2Body* lander() { return world_ ? world_->lander : nullptr; }
  b2Body* ground() { return world_ ? world_->ground : nullptr; }
  b2Body* leg(int k) { return world_ ? world_->legs[std::size_t(k)] : nullptr; }
  b2RevoluteJoint* leg_joint(int k) { return world_ ? world_->leg_joints[std::size_t(k)] : nullptr; }
  // The environment's own random stream (as left by the last reset or step).
  const Rng& rng() const { return rng_; }

 private:
  // Gymnasium's wind profile tanh(sin(0.02 k) + sin(0.01 π k)), in [-1, 1].
  static double wind_wave(std::int64_t k) {
    const double x = static_cast<double>(k);
    return std::tanh(std::sin(0.02 * x) + std::sin(0.01 * std::numbers::pi * x));
  }

  // Draw order per reset (reference §1.9): 12 heights, the push (x, y), the wind phases.
  void build_world() {
    world_ = std::make_unique<detail::LanderWorld>(config_.gravity);
    b2World& world = world_->world;

    std::array<double, chunks + 1> height{};
    for (double& h : height) h = T == LanderTerrain::Flat ? helipad_y : rng_.uniform(0.0, world_height / 2);
    for (int i = chunks / 2 - 2; i <= chunks / 2 + 2; ++i) height[std::size_t(i)] = helipad_y;
    for (int i = 0; i < chunks; ++i) {
      // i = 0 wraps around to the last height, as Python's h[-1] does.
      const double before = height[std::size_t(i == 0 ? chunks : i - 1)];
      terrain_x_[std::size_t(i)] = world_width / (chunks - 1) * i;
      terrain_y_[std::size_t(i)] = 0.33 * (before + height[std::size_t(i)] + height[std::size_t(i + 1)]);
    }

    b2BodyDef ground_def;  // static by default
    world_->ground = world.CreateBody(&ground_def);
    b2EdgeShape edge;
    edge.SetTwoSided(b2Vec2(0.0f, 0.0f), detail::box2d_vector(world_width, 0.0));
    world_->ground->CreateFixture(&edge, 0.0f);  // default friction 0.2
    for (std::size_t i = 0; i + 1 < chunks; ++i) {
      edge.SetTwoSided(detail::box2d_vector(terrain_x_[i], terrain_y_[i]),
                       detail::box2d_vector(terrain_x_[i + 1], terrain_y_[i + 1]));
      b2FixtureDef fixture;
      fixture.shape = &edge;
      fixture.density = 0.0f;
      fixture.friction = 0.1f;
      world_->ground->CreateFixture(&fixture);
    }

    b2BodyDef lander_def;
    lander_def.type = b2_dynamicBody;
    lander_def.position = detail::box2d_vector(world_width / 2, world_height);
    world_->lander = world.CreateBody(&lander_def);
    std::array<b2Vec2, lander_polygon.size()> vertices;
    for (std::size_t i = 0; i < vertices.size(); ++i)
      vertices[i] = detail::box2d_vector(lander_polygon[i][0], lander_polygon[i][1]);
    b2PolygonShape hull;
    hull.Set(vertices.data(), static_cast<int32>(vertices.size()));
    b2FixtureDef lander_fixture;
    lander_fixture.shape = &hull;
    lander_fixture.density = static_cast<float>(lander_density);
    lander_fixture.friction = 0.1f;
    lander_fixture.restitution = 0.0f;
    lander_fixture.filter.categoryBits = lander_category;
    lander_fixture.filter.maskBits = ground_category;
    world_->lander->CreateFixture(&lander_fixture);
    const double push_x = rng_.uniform(-initial_random, initial_random);
    const double push_y = rng_.uniform(-initial_random, initial_random);
    world_->lander->ApplyForceToCenter(detail::box2d_vector(push_x, push_y), true);  // cleared after one Step

    for (int k = 0; k < 2; ++k) {
      const double i = k == 0 ? -1.0 : 1.0;  // legs[0] is Gymnasium's i = -1, on the +x side
      b2BodyDef leg_def;
      leg_def.type = b2_dynamicBody;
      leg_def.position = detail::box2d_vector(world_width / 2 - i * leg_away, world_height);
      leg_def.angle = static_cast<float>(i * 0.05);
      b2Body* leg = world.CreateBody(&leg_def);
      b2PolygonShape box;
      box.SetAsBox(static_cast<float>(leg_half_width), static_cast<float>(leg_half_height));
      b2FixtureDef leg_fixture;
      leg_fixture.shape = &box;
      leg_fixture.density = static_cast<float>(leg_density);
      leg_fixture.restitution = 0.0f;
      leg_fixture.filter.categoryBits = leg_category;
      leg_fixture.filter.maskBits = ground_category;
      leg->CreateFixture(&leg_fixture);

      b2RevoluteJointDef joint;  // no Initialize(): referenceAngle stays 0, as in pybox2d
      joint.bodyA = world_->lander;
      joint.bodyB = leg;
      joint.localAnchorA = b2Vec2(0.0f, 0.0f);
      joint.localAnchorB = detail::box2d_vector(i * leg_away, leg_down);
      joint.enableMotor = true;
      joint.enableLimit = true;
      joint.maxMotorTorque = static_cast<float>(leg_spring_torque);
      joint.motorSpeed = static_cast<float>(leg_motor_speed * i);
      joint.lowerAngle = static_cast<float>(k == 0 ? 0.4 : -0.9);
      joint.upperAngle = static_cast<float>(k == 0 ? 0.9 : -0.4);
      world_->legs[std::size_t(k)] = leg;
      world_->leg_joints[std::size_t(k)] = static_cast<b2RevoluteJoint*>(world.CreateJoint(&joint));
    }
    world_->contacts.lander = world_->lander;
    world_->contacts.legs = world_->legs;

    if (config_.enable_wind) {  // integers in [-9999, 9999), redrawn every reset as in v3
      wind_index_ = static_cast<std::int64_t>(rng_.below(19998)) - 9999;
      torque_index_ = static_cast<std::int64_t>(rng_.below(19998)) - 9999;
    }
  }

  // Two dispersion draws every step, whether or not an engine fires (reference §1.3).
  void fire_engines(const Throttle& throttle) {
    b2Body* lander = world_->lander;
    const double angle = lander->GetAngle();
    const double tip_x = std::sin(angle), tip_y = std::cos(angle);
    const double side_x = -tip_y, side_y = tip_x;
    const double dispersion_0 = rng_.uniform(-1.0, 1.0) / scale;
    const double dispersion_1 = rng_.uniform(-1.0, 1.0) / scale;
    const b2Vec2 origin = lander->GetPosition();
    if (throttle.main > 0.0) {
      const double along = main_engine_y_location + 2.0 * dispersion_0;
      const double ox = tip_x * along + side_x * dispersion_1;
      const double oy = -tip_y * along - side_y * dispersion_1;
      const double power = main_engine_power * throttle.main;
      lander->ApplyLinearImpulse(detail::box2d_vector(-ox * power, -oy * power),
                                 detail::box2d_vector(origin.x + ox, origin.y + oy), true);
    }
    if (throttle.side_direction != 0) {
      const double across = 3.0 * dispersion_1 + throttle.side_direction * side_engine_away;
      const double ox = tip_x * dispersion_0 + side_x * across;
      const double oy = -tip_y * dispersion_0 - side_y * across;
      const double power = side_engine_power * throttle.side;
      lander->ApplyLinearImpulse(
          detail::box2d_vector(-ox * power, -oy * power),
          detail::box2d_vector(origin.x + ox - tip_x * side_engine_x, origin.y + oy + tip_y * side_engine_height),
          true);
    }
  }

  LunarLanderConfig config_;
  Rng rng_;
  std::unique_ptr<detail::LanderWorld> world_;
  std::array<double, chunks> terrain_x_{};
  std::array<double, chunks> terrain_y_{};
  std::optional<double> previous_shaping_;
  std::int64_t wind_index_ = 0;
  std::int64_t torque_index_ = 0;
  int elapsed_steps_ = 0;
};

using LunarLanderDiscrete = LunarLander<LanderActions::Discrete>;
using LunarLanderContinuous = LunarLander<LanderActions::Continuous>;

static_assert(Environment<LunarLanderDiscrete> && DiscreteActions<LunarLanderDiscrete>);
static_assert(Environment<LunarLanderContinuous> && ContinuousActions<LunarLanderContinuous>);

}  // namespace gcrl::env
