// Steady state allocates nothing: a GCSL training step (relabelled batch, forward, backward,
// Adam), acting, and environment steps, after one warm-up. Eigen's own allocations are
// caught by EIGEN_RUNTIME_NO_MALLOC; everything else by counting operator new
// (counting_allocator.hpp). The binary defines the Eigen setting for all its translation units.
#include <doctest/doctest.h>

#include "counting_allocator.hpp"

#include <atomic>
#include <cstdlib>
#include <new>

#include "gcrl/algo/evaluate.hpp"
#include "gcrl/algo/hindsight.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/point_mass.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/attention.hpp"
#include "gcrl/nn/dropout.hpp"
#include "gcrl/nn/layer_norm.hpp"
#include "gcrl/nn/bf16_inference.hpp"
#include "gcrl/nn/int8_inference.hpp"
#include "gcrl/nn/mlp_policy.hpp"


using namespace gcrl;

template <int Threads>
void check_steady_state() {
  using Env = env::Discretized<env::PointMass<env::Layout::Rooms>>;
  using Policy = nn::GcslMlpPolicy<float, 2, 2, 9>;
  nn::set_num_threads(Threads);
  Env env;
  Rng rng(0);
  Policy policy(rng);
  nn::Adam<float> adam(policy.parameters(), {5e-4, 0.9, 0.999, 1e-8, 0.0});
  nn::Bf16Actor<Policy> bf16_actor(policy);  // the opt-in reduced-precision acting paths
  nn::Int8Actor<Policy> int8_actor(policy);
  algo::TrajectoryBuffer<2> buffer(100, 50);
  std::vector<float> states(100);
  std::vector<int> actions(50);
  for (int k = 0; k < 100; ++k) {
    for (auto& s : states) s = float(rng.uniform(-0.5, 0.5));
    for (auto& a : actions) a = int(rng.below(9));
    buffer.add(states, actions);
  }
  Policy::Batch batch;
  auto iteration = [&] {
    algo::sample_hindsight_batch<Env>(buffer, 256, false, rng, batch);
    policy.parameters().zero_grad();
    policy.accumulate_gradients(batch);
    adam.step(policy.parameters());
    const auto goal = env.sample_goal(rng);
    auto observation = env.reset(rng);
    for (int t = 0; t < 50; ++t)
      observation = env.step(policy.act(observation, goal, ActionMode::Sample, rng)).observation;
    bf16_actor.sync(policy);
    int8_actor.sync(policy);
    for (int t = 0; t < 10; ++t)
      observation = env.step(bf16_actor.act(observation, goal, ActionMode::Greedy, rng)).observation;
    for (int t = 0; t < 10; ++t)
      observation = env.step(int8_actor.act(observation, goal, ActionMode::Greedy, rng)).observation;
    algo::evaluate(env, policy, 2, 20, rng);  // with its goal-sensitivity check
  };
  iteration();  // warm-up: workspaces are sized here
  const long before = allocations.load();
  Eigen::internal::set_is_malloc_allowed(false);
  for (int i = 0; i < 5; ++i) iteration();
  Eigen::internal::set_is_malloc_allowed(true);
  CHECK(allocations.load() - before == 0);
  nn::set_num_threads(1);
}

TEST_CASE("no allocation in a steady-state GCSL iteration, one thread") { check_steady_state<1>(); }
TEST_CASE("no allocation in a steady-state GCSL iteration, two threads") { check_steady_state<2>(); }

// A pre-LN attention sub-block (LayerNorm → self-attention, causal + key padding → dropout)
// and a cross-attention, forward and backward, on both attention algorithms.
template <int Threads>
void check_attention_steady_state() {
  nn::set_num_threads(Threads);
  constexpr int d = 32;
  using Attention = nn::MultiHeadAttention<float, d, 4>;
  const int batch = 8, length = 50, goals = 2;
  ParameterArena<float> arena(nn::LayerNorm<float, d>::arena_size + 2 * Attention::arena_size);
  nn::LayerNorm<float, d> norm(arena, "norm");
  Attention self_attention(arena, "self_attn", 0.1, Rng(1));
  Attention cross_attention(arena, "cross_attn");
  nn::Dropout<float, d> dropout(0.1, Rng(2));
  Rng rng(3);
  norm.init_default();
  self_attention.init_default(rng);
  cross_attention.init_default(rng);
  Rows<float, d> x(batch * length, d), memory(batch * goals, d), dy(batch * length, d);
  for (auto* m : {&x, &memory, &dy})
    for (Eigen::Index i = 0; i < m->size(); ++i) m->data()[i] = float(rng.normal());
  std::vector<std::uint8_t> padding(std::size_t(batch) * length, 0);
  for (int b = 0; b < batch; ++b)
    for (int t = 10 + b; t < length - 1; ++t) padding[std::size_t(b * length + t)] = 1;
  const nn::AttentionMask self_mask{.causal = true, .key_padding = padding};
  Rows<float, d> normed, attended, dropped, dnormed, dx, dquery, dmemory;
  nn::LayerNorm<float, d>::Workspace norm_ws;
  nn::Dropout<float, d>::Workspace dropout_ws;
  Attention::Workspace self_ws, cross_ws;
  auto iteration = [&] {
    arena.zero_grad();
    norm.forward(x, normed, norm_ws);
    attended = self_attention.forward(normed, batch, self_mask, self_ws);
    dropout.forward(attended, dropped, dropout_ws);
    const auto& fused = cross_attention.forward(dropped, memory, batch, nn::AttentionMask{}, cross_ws);
    (void)fused;
    cross_attention.backward(dropped, memory, dy, cross_ws, &dquery, &dmemory);
    nn::Dropout<float, d>::backward(dquery, dropout_ws, dquery);
    self_attention.backward(normed, dquery, self_ws, &dnormed);
    norm.backward(x, dnormed, norm_ws, &dx);
  };
  for (auto algorithm : {nn::AttentionAlgorithm::Direct, nn::AttentionAlgorithm::Flash}) {
    self_attention.set_algorithm(algorithm);
    cross_attention.set_algorithm(algorithm);
    iteration();  // warm-up: workspaces are sized here
    const long before = allocations.load();
    Eigen::internal::set_is_malloc_allowed(false);
    for (int i = 0; i < 3; ++i) iteration();
    Eigen::internal::set_is_malloc_allowed(true);
    CHECK(allocations.load() - before == 0);
  }
  nn::set_num_threads(1);
}

TEST_CASE("no allocation in steady-state attention forward + backward, one thread") {
  check_attention_steady_state<1>();
}
TEST_CASE("no allocation in steady-state attention forward + backward, two threads") {
  check_attention_steady_state<2>();
}
