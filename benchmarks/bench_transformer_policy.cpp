// The transformer GCSL policies' training step (hindsight batch of 256 from a buffer of
// random 50-step trajectories, forward, loss, backward, Adam, and the EMA update for +tgt) and
// their batch-1 acting latency (one forward over the episode's history), on lunar's shapes
// (obs 8, goal 5, 4 actions). scripts/torch_gcsl_policy_bench times the same model in PyTorch.
//   bench_transformer_policy --benchmark_filter=gated
// train_step/N trains in length groups of N sequences (32, the default), train_step/0 in one
// padded batch. episode/ is one GCSL episode's compute (50 acting calls, 50 updates); the _2t
// names run on two threads.
#include <benchmark/benchmark.h>

#include <vector>

#include "gcrl/algo/hindsight.hpp"
#include "gcrl/algo/trajectory_buffer.hpp"
#include "gcrl/env/lunar_goal.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/nn/target_network_policy.hpp"
#include "gcrl/nn/transformer_policy.hpp"

namespace {

using LunarShapes = gcrl::env::LunarGoal;

constexpr int horizon = 50;
constexpr int batch_size = 256;

gcrl::algo::TrajectoryBuffer<8> random_buffer(gcrl::Rng& rng) {
  gcrl::algo::TrajectoryBuffer<8> buffer(1000, horizon);
  std::vector<float> states(horizon * 8);
  std::vector<int> actions(horizon);
  for (int i = 0; i < 1000; ++i) {
    for (auto& x : states) x = float(rng.normal());
    for (auto& a : actions) a = int(rng.below(4));
    buffer.add(states, actions);
  }
  return buffer;
}

template <class Policy, int Threads = 1>
void train_step(benchmark::State& state) {
  gcrl::nn::set_num_threads(Threads);
  gcrl::Rng rng(0);
  Policy policy(rng);
  const int group_size = state.range(0) == 0 ? batch_size : static_cast<int>(state.range(0));
  if constexpr (requires { policy.online().set_group_size(1); })
    policy.online().set_group_size(group_size);
  else
    policy.set_group_size(group_size);
  gcrl::nn::Adam<float> adam(policy.parameters(), {5e-4, 0.9, 0.999, 1e-8, 0.0});
  const auto buffer = random_buffer(rng);
  std::vector<typename Policy::Batch> batches(8);
  for (auto& batch : batches)
    gcrl::algo::sample_hindsight_batch<LunarShapes>(buffer, batch_size, Policy::needs_trajectories, rng, batch);
  std::size_t next = 0;
  for (auto _ : state) {
    policy.parameters().zero_grad();
    benchmark::DoNotOptimize(policy.accumulate_gradients(batches[next++ % batches.size()]));
    adam.step(policy.parameters());
    if constexpr (requires { policy.after_optimizer_step(); }) policy.after_optimizer_step();
  }
  state.counters["params"] = double(policy.parameters().parameter_count());
  gcrl::nn::set_num_threads(1);
}

// Acting at step t of an episode: the history holds t + 1 observations.
template <class Policy>
void act_step(benchmark::State& state) {
  gcrl::Rng rng(0);
  Policy policy(rng);
  const int history = static_cast<int>(state.range(0));
  gcrl::Vec<double, 8> observation = gcrl::Vec<double, 8>::Random();
  gcrl::Vec<double, 5> goal = gcrl::Vec<double, 5>::Random();
  for (auto _ : state) {
    state.PauseTiming();
    policy.reset_episode();
    for (int t = 0; t + 1 < history; ++t) policy.logits(observation, goal);
    state.ResumeTiming();
    benchmark::DoNotOptimize(policy.logits(observation, goal).data());
  }
}

// One GCSL episode's compute after the random phase: 50 acting forwards over the growing
// history, then 50 updates (hindsight batch of 256 sampled from the buffer, forward, backward,
// Adam, EMA), as gcsl::train does per episode (environment physics excluded: lunar's 50 steps
// cost about 1.3 ms). env_steps/s = 50 per episode.
template <class Policy, int Threads = 1>
void episode(benchmark::State& state) {
  gcrl::nn::set_num_threads(Threads);
  gcrl::Rng rng(0);
  Policy policy(rng);
  gcrl::nn::Adam<float> adam(policy.parameters(), {5e-4, 0.9, 0.999, 1e-8, 0.0});
  const auto buffer = random_buffer(rng);
  typename Policy::Batch batch;
  gcrl::Vec<double, 8> observation = gcrl::Vec<double, 8>::Random();
  gcrl::Vec<double, 5> goal = gcrl::Vec<double, 5>::Random();
  for (auto _ : state) {
    policy.reset_episode();
    for (int t = 0; t < horizon; ++t) {
      benchmark::DoNotOptimize(policy.logits(observation, goal).data());
      observation(t % 8) += 0.01;
    }
    for (int u = 0; u < horizon; ++u) {
      gcrl::algo::sample_hindsight_batch<LunarShapes>(buffer, batch_size, Policy::needs_trajectories, rng, batch);
      policy.parameters().zero_grad();
      benchmark::DoNotOptimize(policy.accumulate_gradients(batch));
      adam.step(policy.parameters());
      if constexpr (requires { policy.after_optimizer_step(); }) policy.after_optimizer_step();
    }
  }
  state.counters["env_steps/s"] = benchmark::Counter(double(horizon), benchmark::Counter::kIsIterationInvariantRate);
  gcrl::nn::set_num_threads(1);
}

namespace presets = gcrl::nn::presets;
template <class Config>
using Policy = gcrl::nn::TransformerPolicy<float, LunarShapes, Config>;
template <class Config>
using WithTarget = gcrl::nn::TargetNetworkPolicy<Policy<Config>>;

}  // namespace

BENCHMARK(train_step<WithTarget<presets::Gated<true>>>)->Name("train_step/gated+tgt+vr")->Arg(32)->Arg(16)->Arg(64)->Arg(0)->Unit(benchmark::kMillisecond);
BENCHMARK(train_step<Policy<presets::Gated<false>>>)->Name("train_step/gated")->Arg(32)->Unit(benchmark::kMillisecond);
BENCHMARK(train_step<Policy<presets::Constrained<false>>>)->Name("train_step/constrained")->Arg(32)->Unit(benchmark::kMillisecond);
BENCHMARK(train_step<Policy<presets::FullS<false>>>)->Name("train_step/full-s")->Arg(32)->Unit(benchmark::kMillisecond);
BENCHMARK(train_step<Policy<presets::FullL<false>>>)->Name("train_step/full-l")->Arg(32)->Unit(benchmark::kMillisecond);
BENCHMARK(episode<WithTarget<presets::Gated<true>>>)->Name("episode/gated+tgt+vr")->Unit(benchmark::kMillisecond)->MinTime(2.0);
BENCHMARK(train_step<WithTarget<presets::Gated<true>>, 2>)->Name("train_step_2t/gated+tgt+vr")->Arg(32)->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(episode<WithTarget<presets::Gated<true>>, 2>)->Name("episode_2t/gated+tgt+vr")->UseRealTime()->Unit(benchmark::kMillisecond)->MinTime(2.0);
BENCHMARK(act_step<Policy<presets::Gated<true>>>)->Name("act/gated+vr")->Arg(1)->Arg(25)->Arg(50)->Unit(benchmark::kMicrosecond);
