// Environment steps per second of the pusher and door tasks through Discretized<Env, 3> (as
// GCSL runs them), against the bare MuJoCo loop each step makes (set the mocap target,
// mj_step, frame_skip times) on the same model, so the wrapper overhead reads off as the
// ratio. Both run the same action sequence and the same 50-step episodes from the same
// starts, so the physics, contacts included, is identical.
#include <benchmark/benchmark.h>
#include <mujoco/mujoco.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/door.hpp"
#include "gcrl/env/pusher.hpp"

namespace {

using gcrl::env::Discretized;
using gcrl::env::Door;
using gcrl::env::Pusher;

constexpr int horizon = 50;
constexpr std::uint64_t seed = 1;

std::vector<int> action_sequence(int num_actions) {
  gcrl::Rng rng(seed + 1);
  std::vector<int> actions(4096);
  for (int& a : actions) a = static_cast<int>(rng.below(static_cast<std::uint64_t>(num_actions)));
  return actions;
}

template <class Env>
void BM_DiscretizedStep(benchmark::State& state) {
  Discretized<Env, 3> env;
  gcrl::Rng rng(seed);
  const std::vector<int> actions = action_sequence(Discretized<Env, 3>::num_actions);
  std::size_t t = 0;
  for (auto _ : state) {
    if (t % horizon == 0) benchmark::DoNotOptimize(env.reset(rng));
    auto result = env.step(actions[t % actions.size()]);
    benchmark::DoNotOptimize(result);
    ++t;
  }
  state.counters["steps/s"] = benchmark::Counter(static_cast<double>(state.iterations()),
                                                 benchmark::Counter::kIsRate);
}

// The bare loop: what Env::step does to MuJoCo, written out. `Axes` hand axes, digit d of
// the action index drives axis d; the target slides from the hand to its end point with the
// weld's lead (gcrl/env/mocap_hand.hpp).
template <int Axes, class Reset>
void bare_loop(benchmark::State& state, const mjModel* model, int frame_skip, const std::array<double, Axes>& low,
               const std::array<double, Axes>& high, Reset reset) {
  mjData* data = mj_makeData(model);
  const double lead_time = 2.0 * model->eq_solref[0] * model->eq_solref[1] * model->eq_solref[1] - model->opt.timestep;
  const double duration = frame_skip * model->opt.timestep;
  gcrl::Rng rng(seed);
  int num_actions = 1;
  for (int k = 0; k < Axes; ++k) num_actions *= 3;
  const std::vector<int> actions = action_sequence(num_actions);
  std::size_t t = 0;
  for (auto _ : state) {
    if (t % horizon == 0) {
      mj_resetData(model, data);
      reset(data, rng);
      for (int k = 0; k < Axes; ++k) data->mocap_pos[k] = data->qpos[k];
      mj_forward(model, data);
    }
    int a = actions[t % actions.size()];
    std::array<double, Axes> start{}, end{};
    for (int k = 0; k < Axes; ++k, a /= 3) {
      start[k] = data->qpos[k];
      end[k] = std::clamp(start[k] + 0.02 * (a % 3 - 1), low[k], high[k]);
    }
    for (int i = 1; i <= frame_skip; ++i) {
      const double fraction = static_cast<double>(i) / frame_skip;
      for (int k = 0; k < Axes; ++k) {
        data->mocap_pos[k] = start[k] + fraction * (end[k] - start[k]) + (end[k] - start[k]) * lead_time / duration;
      }
      mj_step(model, data);
    }
    benchmark::DoNotOptimize(data->qpos[0]);
    benchmark::DoNotOptimize(data->qpos[3]);
    ++t;
  }
  mj_deleteData(data);
  state.counters["steps/s"] = benchmark::Counter(static_cast<double>(state.iterations()),
                                                 benchmark::Counter::kIsRate);
}

void BM_BarePusherStep(benchmark::State& state) {
  bare_loop<2>(state, Pusher::shared_model().get(), Pusher::frame_skip, Pusher::workspace_low, Pusher::workspace_high,
               [](mjData* data, gcrl::Rng& rng) {
                 // The same draws as Pusher::reset: hand, then the puck until it clears the hand.
                 data->qpos[0] = rng.uniform(-0.20, -0.17);
                 data->qpos[1] = rng.uniform(0.50, 0.53);
                 do {
                   data->qpos[2] = rng.uniform(-0.17, -0.10);
                   data->qpos[3] = rng.uniform(0.53, 0.60);
                 } while (std::hypot(data->qpos[2] - data->qpos[0], data->qpos[3] - data->qpos[1]) <= 0.055);
                 data->mocap_pos[2] = Pusher::hand_z;
               });
}

void BM_BareDoorStep(benchmark::State& state) {
  bare_loop<3>(state, Door::shared_model().get(), Door::frame_skip, Door::hand_low, Door::hand_high,
               [](mjData* data, gcrl::Rng&) {
                 data->qpos[0] = -0.05;
                 data->qpos[1] = 0.635;
                 data->qpos[2] = 0.225;
               });
}

BENCHMARK(BM_BarePusherStep);
BENCHMARK_TEMPLATE(BM_DiscretizedStep, Pusher);
BENCHMARK(BM_BareDoorStep);
BENCHMARK_TEMPLATE(BM_DiscretizedStep, Door);

}  // namespace
