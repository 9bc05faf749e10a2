// Environment steps per second of the Box2D lunar lander, against the bare Box2D calls one
// step makes (two dispersion draws, the engine impulses, b2World::Step(1/50, 180, 60)), so the
// wrapper's overhead (observation, shaping reward, termination tests) reads off as the ratio.
// Both loops run the same uniform-random discrete actions on worlds built by the same
// env.reset(), and reset at the same steps (where the environment's episodes ended in a dry
// run), so they simulate the very same trajectories; the setup checks that they do.
// Also: the continuous lander and the GCSL goal variant (2 physics steps per step).
#include <benchmark/benchmark.h>
#include <box2d/box2d.h>

#include <cmath>
#include <cstdint>
#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/env/lunar_goal.hpp"
#include "gcrl/env/lunar_lander.hpp"

namespace {

using gcrl::Rng;
using gcrl::env::LunarGoal;
using Lander = gcrl::env::LunarLanderDiscrete;

constexpr std::uint64_t seed = 1;
constexpr int episodes_per_cycle = 64;  // then the worlds repeat (the rng is reseeded)

// The action of step t of every episode, and where the environment's episodes end.
struct Schedule {
  std::vector<int> actions;
  std::vector<int> episode_lengths;
};

Schedule make_schedule() {
  Schedule schedule;
  Rng action_rng(seed + 1);
  schedule.actions.resize(Lander::max_episode_steps);
  for (int& a : schedule.actions) a = static_cast<int>(action_rng.below(Lander::num_actions));
  Lander env;
  Rng rng(seed);
  for (int episode = 0; episode < episodes_per_cycle; ++episode) {
    env.reset(rng);
    int length = 0;
    while (true) {
      const auto result = env.step(schedule.actions[std::size_t(length++)]);
      if (result.terminated || result.truncated) break;
    }
    schedule.episode_lengths.push_back(length);
  }
  return schedule;
}

const Schedule& schedule() {
  static const Schedule shared = make_schedule();
  return shared;
}

// One step by hand: the engine impulses of discrete action a and the world step.
void bare_step(b2World& world, b2Body& lander, Rng& dispersion, int a) {
  const double angle = lander.GetAngle();
  const double tip_x = std::sin(angle), tip_y = std::cos(angle);
  const double side_x = -tip_y, side_y = tip_x;
  const double d0 = dispersion.uniform(-1.0, 1.0) / Lander::scale;
  const double d1 = dispersion.uniform(-1.0, 1.0) / Lander::scale;
  const b2Vec2 origin = lander.GetPosition();
  if (a == 2) {
    const double along = Lander::main_engine_y_location + 2.0 * d0;
    const double ox = tip_x * along + side_x * d1, oy = -tip_y * along - side_y * d1;
    const double power = Lander::main_engine_power;
    lander.ApplyLinearImpulse(b2Vec2(float(-ox * power), float(-oy * power)),
                              b2Vec2(float(origin.x + ox), float(origin.y + oy)), true);
  } else if (a == 1 || a == 3) {
    const double across = 3.0 * d1 + (a - 2) * Lander::side_engine_away;
    const double ox = tip_x * d0 + side_x * across, oy = -tip_y * d0 - side_y * across;
    const double power = Lander::side_engine_power;
    lander.ApplyLinearImpulse(b2Vec2(float(-ox * power), float(-oy * power)),
                              b2Vec2(float(origin.x + ox - tip_x * Lander::side_engine_x),
                                     float(origin.y + oy + tip_y * Lander::side_engine_height)),
                              true);
  }
  world.Step(float(Lander::time_step), Lander::velocity_iterations, Lander::position_iterations);
}

// Walks the schedule: calls begin_episode() at each episode start, step(t) for each step.
template <class Begin, class Step>
void run_schedule(benchmark::State& state, Begin&& begin_episode, Step&& step) {
  const Schedule& plan = schedule();
  std::size_t episode = 0;
  int t = 0;
  for (auto _ : state) {
    if (t == 0) {
      if (episode == plan.episode_lengths.size()) episode = 0;
      begin_episode(episode);
    }
    step(t);
    if (++t == plan.episode_lengths[episode]) {
      t = 0;
      ++episode;
    }
  }
  state.counters["steps/s"] = benchmark::Counter(static_cast<double>(state.iterations()),
                                                 benchmark::Counter::kIsRate);
}

void BM_BareBox2dLanderStep(benchmark::State& state) {
  Lander env;
  Rng rng(seed), dispersion;
  // Check once that the hand-written step reproduces the environment's first episode exactly.
  {
    Lander reference;
    Rng reference_rng(seed), bare_rng(seed);
    reference.reset(reference_rng);
    env.reset(bare_rng);
    dispersion = env.rng();
    for (int t = 0; t < schedule().episode_lengths[0]; ++t) {
      reference.step(schedule().actions[std::size_t(t)]);
      bare_step(*env.world(), *env.lander(), dispersion, schedule().actions[std::size_t(t)]);
    }
    const b2Vec2 a = reference.lander()->GetPosition(), b = env.lander()->GetPosition();
    if (a.x != b.x || a.y != b.y) {
      state.SkipWithError("the bare loop does not reproduce the environment's trajectory");
      return;
    }
  }
  run_schedule(
      state,
      [&](std::size_t episode) {
        if (episode == 0) rng.reseed(seed);
        env.reset(rng);
        dispersion = env.rng();
      },
      [&](int t) {
        bare_step(*env.world(), *env.lander(), dispersion, schedule().actions[std::size_t(t)]);
        const b2Vec2 position = env.lander()->GetPosition();
        benchmark::DoNotOptimize(position);
      });
}

void BM_LunarLanderStep(benchmark::State& state) {
  Lander env;
  Rng rng(seed);
  run_schedule(
      state,
      [&](std::size_t episode) {
        if (episode == 0) rng.reseed(seed);
        benchmark::DoNotOptimize(env.reset(rng));
      },
      [&](int t) {
        auto result = env.step(schedule().actions[std::size_t(t)]);
        benchmark::DoNotOptimize(result);
      });
}

// Continuous throttles drawn uniformly; fixed 100-step episodes (crashes included).
void BM_LunarLanderContinuousStep(benchmark::State& state) {
  gcrl::env::LunarLanderContinuous env;
  Rng rng(seed), action_rng(seed + 1);
  std::vector<gcrl::Vec<double, 2>> actions(4096);
  for (auto& a : actions) a = gcrl::Vec<double, 2>(action_rng.uniform(-1.0, 1.0), action_rng.uniform(-1.0, 1.0));
  std::size_t t = 0;
  for (auto _ : state) {
    if (t % 100 == 0) benchmark::DoNotOptimize(env.reset(rng));
    auto result = env.step(actions[t % actions.size()]);
    benchmark::DoNotOptimize(result);
    ++t;
  }
  state.counters["steps/s"] = benchmark::Counter(static_cast<double>(state.iterations()),
                                                 benchmark::Counter::kIsRate);
}

// GCSL's episodes: a goal, a reset, 50 steps of 2 physics steps each.
void BM_LunarGoalStep(benchmark::State& state) {
  LunarGoal env;
  Rng rng(seed);
  const std::vector<int>& actions = schedule().actions;
  std::size_t t = 0;
  for (auto _ : state) {
    if (t % LunarGoal::max_episode_steps == 0) {
      benchmark::DoNotOptimize(env.sample_goal(rng));
      benchmark::DoNotOptimize(env.reset(rng));
    }
    auto result = env.step(actions[t % actions.size()]);
    benchmark::DoNotOptimize(result);
    ++t;
  }
  state.counters["steps/s"] = benchmark::Counter(static_cast<double>(state.iterations()),
                                                 benchmark::Counter::kIsRate);
}

BENCHMARK(BM_BareBox2dLanderStep);
BENCHMARK(BM_LunarLanderStep);
BENCHMARK(BM_LunarLanderContinuousStep);
BENCHMARK(BM_LunarGoalStep);

}  // namespace
