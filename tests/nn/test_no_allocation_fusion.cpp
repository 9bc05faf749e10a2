// Steady state allocates nothing in gated goal fusion: forward + backward of both forms, the
// single-key, few-keys and general attention paths, dropout on,
// one and two threads. Part of the test_no_allocation binary (counting_allocator.hpp).
#include <doctest/doctest.h>

#include "counting_allocator.hpp"

#include <atomic>
#include <cstdlib>
#include <new>

#include "gcrl/nn/gated_fusion.hpp"

using namespace gcrl;

template <class Fusion>
void check_steady_state(int threads, int goal_tokens, nn::GatedFusionPath path = nn::GatedFusionPath::Auto) {
  constexpr int d = Fusion::d_model;
  nn::set_num_threads(threads);
  const int batch = 16, steps = 20;
  ParameterArena<float> arena(Fusion::arena_size);
  Fusion fusion(arena, "fusion", 0.1);
  Rng rng(3);
  fusion.init_default(rng);
  fusion.set_path(path);
  Rows<float, d> tokens(batch * steps, d), goal(batch * goal_tokens, d), dy(batch * steps, d);
  for (auto* m : {&tokens, &goal, &dy})
    for (Eigen::Index i = 0; i < m->size(); ++i) m->data()[i] = float(rng.normal());
  Rows<float, d> out, dtokens, dgoal;
  typename Fusion::Workspace ws;
  auto iteration = [&] {
    arena.zero_grad();
    fusion.forward(tokens, goal, batch, steps, out, ws);
    fusion.backward(tokens, goal, dy, ws, &dtokens, &dgoal);
  };
  iteration();  // warm-up: workspaces are sized here
  const long before = allocations.load();
  Eigen::internal::set_is_malloc_allowed(false);
  for (int i = 0; i < 3; ++i) iteration();
  Eigen::internal::set_is_malloc_allowed(true);
  CHECK(allocations.load() - before == 0);
  nn::set_num_threads(1);
}

TEST_CASE("no allocation in steady-state gated fusion forward + backward") {
  using Report = nn::GatedFusion<float, 32, 2>;
  using Plain = nn::GatedFusion<float, 32, 4, nn::GatedFusionForm::Plain>;
  for (int threads : {1, 2}) {
    INFO("threads ", threads);
    for (auto path : {nn::GatedFusionPath::Auto, nn::GatedFusionPath::General}) {
      check_steady_state<Report>(threads, 1, path);
      check_steady_state<Plain>(threads, 1, path);
    }
    for (auto path : {nn::GatedFusionPath::FewKeys, nn::GatedFusionPath::General}) {
      check_steady_state<Report>(threads, 3, path);
      check_steady_state<Plain>(threads, 4, path);
    }
  }
}
