// Environment steps per second of the point-mass tasks through Discretized<PointMass<L>>,
// against the bare MuJoCo loop (set ctrl, mj_step x frame_skip) on the same model, so the
// wrapper overhead reads off as the ratio. Both run the same action sequence and the same
// 50-step episodes (reset = mj_resetData, place the ball, mj_forward), so the physics,
// contacts included, is identical.
#include <benchmark/benchmark.h>
#include <mujoco/mujoco.h>

#include <cstdint>
#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/point_mass.hpp"

namespace {

using gcrl::env::Discretized;
using gcrl::env::Layout;
using gcrl::env::PointMass;

constexpr int horizon = 50;
constexpr std::uint64_t seed = 1;

std::vector<int> action_sequence(int num_actions) {
  gcrl::Rng rng(seed + 1);
  std::vector<int> actions(4096);
  for (int& a : actions) a = static_cast<int>(rng.below(static_cast<std::uint64_t>(num_actions)));
  return actions;
}

template <Layout L>
void BM_DiscretizedPointMassStep(benchmark::State& state) {
  using Env = Discretized<PointMass<L>>;
  Env env;
  gcrl::Rng rng(seed);
  const std::vector<int> actions = action_sequence(Env::num_actions);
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

template <Layout L>
void BM_BareMujocoStep(benchmark::State& state) {
  using Env = Discretized<PointMass<L>>;
  const mjModel* model = PointMass<L>::shared_model().get();
  mjData* data = mj_makeData(model);
  gcrl::Rng rng(seed);
  const std::vector<int> actions = action_sequence(Env::num_actions);
  std::size_t t = 0;
  for (auto _ : state) {
    if (t % horizon == 0) {
      mj_resetData(model, data);
      data->qpos[0] = rng.uniform(-0.33, -0.27);
      data->qpos[1] = rng.uniform(-0.33, -0.27);
      mj_forward(model, data);
    }
    const int a = actions[t % actions.size()];
    data->ctrl[0] = static_cast<double>(a % 3) - 1.0;
    data->ctrl[1] = static_cast<double>(a / 3) - 1.0;
    for (int i = 0; i < PointMass<L>::frame_skip; ++i) mj_step(model, data);
    benchmark::DoNotOptimize(data->qpos[0]);
    benchmark::DoNotOptimize(data->qpos[1]);
    ++t;
  }
  mj_deleteData(data);
  state.counters["steps/s"] = benchmark::Counter(static_cast<double>(state.iterations()),
                                                 benchmark::Counter::kIsRate);
}

BENCHMARK_TEMPLATE(BM_BareMujocoStep, Layout::Empty);
BENCHMARK_TEMPLATE(BM_DiscretizedPointMassStep, Layout::Empty);
BENCHMARK_TEMPLATE(BM_BareMujocoStep, Layout::Rooms);
BENCHMARK_TEMPLATE(BM_DiscretizedPointMassStep, Layout::Rooms);

}  // namespace

