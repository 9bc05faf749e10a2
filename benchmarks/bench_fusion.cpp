// Gated goal fusion (nn/gated_fusion.hpp) on torch_bench.py's workload d — B = 64 sequences of
// T = 60 tokens, d = 128, (heads, Lg) ∈ {(1, 1), (4, 1), (1, 4)}, forward + backward of
// L = mean(out²) and forward only — in the torch_bench form (like for like with its
// GatedFusion module) and in the report's form, plus the report's S-size fusion (d_model 8,
// B = 256, T = 50, one goal token). GFLOP/s is torch_bench.py's nominal count,
// fusion_fwd_flops = 2·B·T·d²·4 + 2·B·Lg·d·2d + 4·B·T·Lg·d (×3 with the backward), whatever
// the work actually done: the single-key path skips most of it. scripts/torch_gated_fusion_bench
// times PyTorch on the same shapes. Args: Lg, threads.
#include <benchmark/benchmark.h>

#include "gcrl/nn/gated_fusion.hpp"

namespace {

using gcrl::Rng;
using gcrl::Rows;
using gcrl::nn::GatedFusion;
using gcrl::nn::GatedFusionForm;

double fusion_fwd_flops(double b, double t, double lg, double d) {
  return 2 * b * t * d * d * 4 + 2 * b * lg * d * 2 * d + 4 * b * t * lg * d;
}

template <GatedFusionForm Form, int D, int Heads, bool Backward>
void gated_fusion(benchmark::State& state, int batch, int steps) {
  using Fusion = GatedFusion<float, D, Heads, Form>;
  const int goal_tokens = int(state.range(0));
  gcrl::nn::set_num_threads(int(state.range(1)));
  gcrl::ParameterArena<float> arena(Fusion::arena_size);
  Fusion fusion(arena, "fusion");
  Rng rng(0);
  fusion.init_default(rng);
  fusion.set_training(false);  // torch_bench's module has no dropout (the report form: dropout off)
  const int rows = batch * steps;
  Rows<float, D> tokens(rows, D), goal(batch * goal_tokens, D), out, dout, dtokens, dgoal;
  for (auto* m : {&tokens, &goal})
    for (Eigen::Index i = 0; i < m->size(); ++i) m->data()[i] = float(rng.normal());
  typename Fusion::Workspace ws;
  const float scale = 2.0f / float(rows * D);
  for (auto _ : state) {
    fusion.forward(tokens, goal, batch, steps, out, ws);
    if constexpr (Backward) {
      arena.zero_grad();
      dout.resize(rows, D);
      dout.array() = scale * out.array();  // d mean(out²) / d out
      fusion.backward(tokens, goal, dout, ws, &dtokens, &dgoal);
    }
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  const double flops = (Backward ? 3 : 1) * fusion_fwd_flops(batch, steps, goal_tokens, D);
  state.counters["GFLOP/s"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  gcrl::nn::set_num_threads(1);
}

template <GatedFusionForm Form, int Heads, bool Backward>
void workload_d(benchmark::State& state) {
  gated_fusion<Form, 128, Heads, Backward>(state, 64, 60);
}
template <bool Backward>
void report_s(benchmark::State& state) {
  gated_fusion<GatedFusionForm::Report, 8, 1, Backward>(state, 256, 50);
}

constexpr auto plain = GatedFusionForm::Plain;
constexpr auto report = GatedFusionForm::Report;

#define WORKLOAD_D(form, heads, backward, name, ...)                                                           \
  BENCHMARK(workload_d<form, heads, backward>)->Name(name)->ArgNames({"Lg", "threads"}) __VA_ARGS__->Unit(     \
      benchmark::kMillisecond)->UseRealTime()

WORKLOAD_D(plain, 1, true, "d_fusion_fwd_bwd/torch_bench_form/H1", ->Args({1, 1})->Args({1, 2})->Args({4, 1})->Args({4, 2}));
WORKLOAD_D(plain, 4, true, "d_fusion_fwd_bwd/torch_bench_form/H4", ->Args({1, 1})->Args({1, 2}));
WORKLOAD_D(plain, 1, false, "d_fusion_fwd/torch_bench_form/H1", ->Args({1, 1})->Args({1, 2})->Args({4, 1})->Args({4, 2}));
WORKLOAD_D(plain, 4, false, "d_fusion_fwd/torch_bench_form/H4", ->Args({1, 1})->Args({1, 2}));
WORKLOAD_D(report, 1, true, "d_fusion_fwd_bwd/report_form/H1", ->Args({1, 1})->Args({1, 2})->Args({4, 1})->Args({4, 2}));
WORKLOAD_D(report, 4, true, "d_fusion_fwd_bwd/report_form/H4", ->Args({1, 1})->Args({1, 2}));
WORKLOAD_D(report, 1, false, "d_fusion_fwd/report_form/H1", ->Args({1, 1})->Args({1, 2})->Args({4, 1})->Args({4, 2}));
WORKLOAD_D(report, 4, false, "d_fusion_fwd/report_form/H4", ->Args({1, 1})->Args({1, 2}));

BENCHMARK(report_s<true>)->Name("report_s_fusion_fwd_bwd/d8/B256/T50")->ArgNames({"Lg", "threads"})->Args({1, 1})
    ->Args({1, 2})->Unit(benchmark::kMicrosecond)->UseRealTime();
BENCHMARK(report_s<false>)->Name("report_s_fusion_fwd/d8/B256/T50")->ArgNames({"Lg", "threads"})->Args({1, 1})
    ->Args({1, 2})->Unit(benchmark::kMicrosecond)->UseRealTime();

}  // namespace
