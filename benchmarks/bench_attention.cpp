// Attention: the kernel alone (softmax(QKᵀ/√d + mask)V over batch·heads = 64 sequences,
// forward and backward, Direct and Flash) and the whole nn::MultiHeadAttention layer on the
// workloads of scripts/torch_attention_bench, which times PyTorch on the same shapes under
// the same names. GFLOP/s counts the matrix-product flops of the visible (unmasked) query-key
// pairs — 4·pairs·head_dim forward, twice that backward — plus the projections for the layer,
// so a causal mask's skipped half is not counted as work done. kernel_KiB is what the
// kernel keeps and uses as scratch: quadratic in T for Direct, linear for Flash.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cstdint>
#include <string>
#include <vector>

#include "gcrl/nn/attention.hpp"

namespace {

using gcrl::Rng;
using gcrl::Rows;
using gcrl::nn::AttentionAlgorithm;
using gcrl::nn::AttentionMask;
namespace attention = gcrl::nn::attention;

enum MaskKind : int { causal = 0, padding = 1, no_mask = 2 };

// Sequence b keeps its first max(1, tk − (b mod 8)·tk/10) keys (as scripts/torch_attention_bench).
std::vector<std::uint8_t> padding_mask(int batch, int tk) {
  std::vector<std::uint8_t> mask(std::size_t(batch) * tk, 0);
  for (int b = 0; b < batch; ++b) {
    const int keep = std::max(1, tk - (b % 8) * tk / 10);
    for (int j = keep; j < tk; ++j) mask[std::size_t(b) * tk + j] = 1;
  }
  return mask;
}

double visible_pairs(int batch, int tq, int tk, int mask_kind) {
  double pairs = 0;
  if (mask_kind == causal) {
    for (int i = 0; i < tq; ++i) pairs += std::min(i + 1, tk);
    return pairs * batch;
  }
  if (mask_kind == padding) {
    for (auto hidden : padding_mask(batch, tk)) pairs += hidden ? 0 : 1;
    return pairs * tq;
  }
  return double(batch) * tq * tk;
}

const char* algorithm_name(AttentionAlgorithm algorithm) {
  return algorithm == AttentionAlgorithm::Direct ? "direct" : algorithm == AttentionAlgorithm::Flash ? "flash" : "auto";
}

// args: T, head_dim, heads, mask kind, algorithm (0 auto, 1 direct, 2 flash), backward (0/1)
void attention_kernel(benchmark::State& state) {
  const int t = int(state.range(0)), dh = int(state.range(1)), heads = int(state.range(2));
  const int mask_kind = int(state.range(3));
  const auto algorithm = AttentionAlgorithm(state.range(4));
  const bool backward = state.range(5) != 0;
  const int batch = 64 / heads, ld = heads * dh;
  Rng rng(0);
  std::vector<float> q(std::size_t(batch) * t * ld), k(q.size()), v(q.size()), out(q.size()), dout(q.size()),
      dq(q.size()), dk(q.size()), dv(q.size());
  for (auto* data : {&q, &k, &v, &dout})
    for (auto& value : *data) value = float(rng.uniform(-2.0, 2.0));
  const auto hidden = padding_mask(batch, t);
  attention::Problem<float> problem{.batch = batch, .heads = heads, .head_dim = dh, .tq = t, .tk = t,
                                    .q = q.data(), .ldq = ld, .k = k.data(), .ldk = ld, .v = v.data(), .ldv = ld};
  if (mask_kind == causal) problem.mask.causal = true;
  if (mask_kind == padding) problem.mask.key_padding = hidden;
  const auto resolved = attention::resolve(algorithm, problem);
  std::vector<float> saved(attention::saved_size(problem, resolved));
  std::vector<float> scratch(std::size_t(attention::parts_for(problem.items())) *
                             std::max(attention::forward_scratch(problem, resolved),
                                      attention::backward_scratch(problem, resolved)));
  attention::forward(problem, resolved, out.data(), ld, saved.data(), scratch.data());
  for (auto _ : state) {
    if (backward) {
      attention::backward(problem, resolved, out.data(), ld, saved.data(), dout.data(), ld, dq.data(), ld, dk.data(),
                          ld, dv.data(), ld, scratch.data());
      benchmark::DoNotOptimize(dq.data());
    } else {
      attention::forward(problem, resolved, out.data(), ld, saved.data(), scratch.data());
      benchmark::DoNotOptimize(out.data());
    }
  }
  const double flops = (backward ? 8.0 : 4.0) * visible_pairs(batch, t, t, mask_kind) * dh * heads;
  state.counters["GFLOP/s"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["kernel_KiB"] = double(saved.size() + scratch.size()) * sizeof(float) / 1024.0;
  state.SetLabel(algorithm_name(resolved));
}

void kernel_arguments(benchmark::internal::Benchmark* b) {
  b->ArgNames({"T", "hd", "heads", "mask", "algo", "bwd"});
  for (int backward : {0, 1})
    for (int dh : {8, 32, 128})
      for (int t : {2, 20, 51, 60, 200, 1000})
        for (int mask : {causal, padding}) b->Args({t, dh, 1, mask, 0, backward});
  // Four heads side by side in each row (a multi-head layer's layout).
  for (int backward : {0, 1}) b->Args({60, 32, 4, causal, 0, backward});
  // Both algorithms where Auto switches (T² = 40 000 > 128²) and far beyond.
  for (int backward : {0, 1})
    for (int t : {128, 200, 1000})
      for (int algorithm : {1, 2}) b->Args({t, 32, 1, causal, algorithm, backward});
}

BENCHMARK(attention_kernel)->Apply(kernel_arguments)->MinTime(0.1)->Unit(benchmark::kMicrosecond);

// The layer: forward only, or forward + backward (dLoss/dy given), one thread.
template <int D, int Heads>
void mha(benchmark::State& state, int batch, int tq, int tk, int mask_kind, bool cross, bool with_backward) {
  using Attention = gcrl::nn::MultiHeadAttention<float, D, Heads>;
  gcrl::ParameterArena<float> arena(Attention::arena_size);
  Attention attn(arena, "attn");
  Rng rng(0);
  attn.init_default(rng);
  Rows<float, D> query(batch * tq, D), memory(batch * tk, D), dy(batch * tq, D), dquery, dmemory;
  for (auto* m : {&query, &memory, &dy})
    for (Eigen::Index i = 0; i < m->size(); ++i) m->data()[i] = float(rng.uniform(-2.0, 2.0));
  const auto hidden = padding_mask(batch, tk);
  AttentionMask mask;
  if (mask_kind == causal) mask.causal = true;
  if (mask_kind == padding) mask.key_padding = hidden;
  typename Attention::Workspace ws;
  for (auto _ : state) {
    if (cross) {
      benchmark::DoNotOptimize(attn.forward(query, memory, batch, mask, ws).data());
      if (with_backward) attn.backward(query, memory, dy, ws, &dquery, &dmemory);
    } else {
      benchmark::DoNotOptimize(attn.forward(query, batch, mask, ws).data());
      if (with_backward) attn.backward(query, dy, ws, &dquery);
    }
  }
  const double projections = 2.0 * batch * tq * D * D * 2 + 2.0 * batch * tk * D * 2 * D;
  const double flops = (projections + 4.0 * visible_pairs(batch, tq, tk, mask_kind) * D) * (with_backward ? 3 : 1);
  state.counters["GFLOP/s"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.SetLabel(algorithm_name(ws.algorithm));
}

template <int D, int Heads>
void register_mha(const std::string& name, int batch, int tq, int tk, int mask_kind, bool cross) {
  for (bool with_backward : {false, true}) {
    benchmark::RegisterBenchmark(((with_backward ? "mha_fwd_bwd/" : "mha_fwd/") + name).c_str(),
                                 [=](benchmark::State& state) {
                                   mha<D, Heads>(state, batch, tq, tk, mask_kind, cross, with_backward);
                                 })
        ->MinTime(0.2)
        ->Unit(benchmark::kMicrosecond);
  }
}

// The shapes of scripts/torch_attention_bench (MHA_SHAPES).
const bool registered = [] {
  register_mha<8, 1>("gcsl-S/B256-T50-d8-h1-pad", 256, 50, 50, padding, false);
  register_mha<32, 1>("gcsl-L/B256-T50-d32-h1-pad", 256, 50, 50, padding, false);
  register_mha<128, 1>("dt/B64-T60-d128-h1-causal", 64, 60, 60, causal, false);
  register_mha<128, 4>("dt/B64-T60-d128-h4-causal", 64, 60, 60, causal, false);
  register_mha<128, 1>("dt/B64-T20-d128-h1-causal", 64, 20, 20, causal, false);
  register_mha<128, 1>("c/B256-T2-d128-h1", 256, 2, 2, no_mask, false);
  register_mha<128, 1>("fusion/B64-Tq60-Tk1-d128-h1", 64, 60, 1, no_mask, true);
  return true;
}();

}  // namespace
