// The GCSL MLP policy: a whole training step (forward, cross-entropy, backward, Adam) at
// batch 256 and batch-1 inference, on the shapes of workloads `a` and `f` of
// ../shared/anchors/torch_bench.py, so scripts/compare_torch can put them side by side.
// The GFLOP/s counter counts matrix-product flops as torch_bench does (training = 3× forward).
#include <benchmark/benchmark.h>

#include <vector>

#include "gcrl/core/goal_conditioned_batch.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/bf16_inference.hpp"
#include "gcrl/nn/int8_inference.hpp"
#include "gcrl/nn/mlp_policy.hpp"

namespace {

constexpr int batch_size = 256;
constexpr int pool = 16;  // distinct batches, cycled, as torch_bench does

template <int In, int... Widths>
constexpr double forward_flops(int batch) {
  double flops = 0;
  int previous = In;
  for (int width : {Widths...}) {
    flops += 2.0 * batch * previous * width;
    previous = width;
  }
  return flops;
}

template <class Policy>
std::vector<typename Policy::Batch> make_batches(gcrl::Rng& rng) {
  std::vector<typename Policy::Batch> batches(pool);
  for (auto& batch : batches) {
    batch.resize(batch_size, 0, false);
    for (int i = 0; i < batch.observations.size(); ++i) batch.observations.data()[i] = float(rng.normal());
    for (int i = 0; i < batch.goals.size(); ++i) batch.goals.data()[i] = float(rng.normal());
    for (auto& action : batch.actions) action = int(rng.below(Policy::num_actions));
  }
  return batches;
}

template <int Obs, int Goal, int Actions, int... Hidden>
void train_step(benchmark::State& state) {
  using Policy = gcrl::nn::MlpPolicy<float, Obs, Goal, Actions, Hidden...>;
  gcrl::nn::set_num_threads(static_cast<int>(state.range(0)));
  gcrl::Rng rng(0);
  Policy policy(rng);
  gcrl::nn::Adam<float> adam(policy.parameters(), {1e-4, 0.9, 0.999, 1e-8, 0.0});
  auto batches = make_batches<Policy>(rng);
  std::size_t next = 0;
  for (auto _ : state) {
    policy.parameters().zero_grad();
    benchmark::DoNotOptimize(policy.accumulate_gradients(batches[next++ % pool]));
    adam.step(policy.parameters());
  }
  state.counters["GFLOP/s"] = benchmark::Counter(3 * forward_flops<Obs + Goal, Hidden..., Actions>(batch_size) * 1e-9,
                                                 benchmark::Counter::kIsIterationInvariantRate);
  state.counters["params"] = double(policy.parameters().parameter_count());
  gcrl::nn::set_num_threads(1);
}

// Batch-1 logits of a fresh input each call, from the policy itself (fp32) or from its opt-in
// reduced-precision copy (gcrl/nn/bf16_inference.hpp, int8_inference.hpp).
enum class Precision { Fp32, Bf16, Int8 };

template <Precision P, int Obs, int Goal, int Actions, int... Hidden>
void infer_batch1(benchmark::State& state) {
  using Policy = gcrl::nn::MlpPolicy<float, Obs, Goal, Actions, Hidden...>;
  gcrl::Rng rng(0);
  Policy policy(rng);
  gcrl::nn::Bf16Actor<Policy> bf16_actor(policy);
  gcrl::nn::Int8Actor<Policy> int8_actor(policy);
  gcrl::Vec<double, Obs> observation;
  gcrl::Vec<double, Goal> goal;
  for (int i = 0; i < Obs; ++i) observation[i] = rng.normal();
  for (int i = 0; i < Goal; ++i) goal[i] = rng.normal();
  for (auto _ : state) {
    observation[0] += 1e-6;
    if constexpr (P == Precision::Bf16) {
      benchmark::DoNotOptimize(bf16_actor.logits(observation, goal).data());
    } else if constexpr (P == Precision::Int8) {
      benchmark::DoNotOptimize(int8_actor.logits(observation, goal).data());
    } else {
      benchmark::DoNotOptimize(policy.logits(observation, goal).data());
    }
  }
}

// Workload a: obs+goal -> 400 -> 400 -> actions, and the report's 400 -> 300 policies.
BENCHMARK(train_step<4, 4, 9, 400, 400>)->Name("a_gcsl_mlp_train/obs4+goal4-400x2-9")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(train_step<8, 8, 9, 400, 400>)->Name("a_gcsl_mlp_train/obs8+goal8-400x2-9")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(train_step<8, 8, 4, 400, 400>)->Name("a_gcsl_mlp_train/obs8+goal8-400x2-4")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(train_step<2, 2, 9, 400, 300>)->Name("a_gcsl_mlp_train/pointmass-400-300-9")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(train_step<8, 5, 4, 400, 300>)->Name("a_gcsl_mlp_train/lunar-400-300-4")->Arg(1)->Arg(2)->UseRealTime();
// Workload f: batch-1 latency.
BENCHMARK(infer_batch1<Precision::Fp32, 4, 4, 9, 400, 400>)->Name("f_infer_b1/mlp-obs4+goal4-9");
BENCHMARK(infer_batch1<Precision::Fp32, 8, 8, 9, 400, 400>)->Name("f_infer_b1/mlp-obs8+goal8-9");
BENCHMARK(infer_batch1<Precision::Fp32, 2, 2, 9, 400, 300>)->Name("f_infer_b1/pointmass-400-300-9");
BENCHMARK(infer_batch1<Precision::Bf16, 4, 4, 9, 400, 400>)->Name("f_infer_b1_bf16/mlp-obs4+goal4-9");
BENCHMARK(infer_batch1<Precision::Bf16, 8, 8, 9, 400, 400>)->Name("f_infer_b1_bf16/mlp-obs8+goal8-9");
BENCHMARK(infer_batch1<Precision::Bf16, 2, 2, 9, 400, 300>)->Name("f_infer_b1_bf16/pointmass-400-300-9");
BENCHMARK(infer_batch1<Precision::Int8, 4, 4, 9, 400, 400>)->Name("f_infer_b1_int8/mlp-obs4+goal4-9");
BENCHMARK(infer_batch1<Precision::Int8, 8, 8, 9, 400, 400>)->Name("f_infer_b1_int8/mlp-obs8+goal8-9");
BENCHMARK(infer_batch1<Precision::Int8, 2, 2, 9, 400, 300>)->Name("f_infer_b1_int8/pointmass-400-300-9");

}  // namespace
