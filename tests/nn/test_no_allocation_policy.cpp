// Acting with a transformer GCSL policy allocates nothing once its first episode has sized the
// acting window: every step of later episodes, the history growing and then full. Part of the
// test_no_allocation binary (counting_allocator.hpp).
#include <doctest/doctest.h>

#include "counting_allocator.hpp"

#include "gcrl/nn/target_network_policy.hpp"
#include "gcrl/nn/transformer_policy.hpp"

using namespace gcrl;

namespace {
struct LunarShapes {
  static constexpr int obs_dim = 8;
  static constexpr int goal_dim = 5;
  static constexpr int num_actions = 4;
};

template <class Policy>
void check_acting_allocates_nothing() {
  Rng rng(1);
  Policy policy(rng);
  RowVec<double, 8> observation = RowVec<double, 8>::Random();
  const RowVec<double, 5> goal = RowVec<double, 5>::Random();
  auto episode = [&](int steps) {
    policy.reset_episode();
    int actions = 0;
    for (int t = 0; t < steps; ++t) {
      actions += policy.act(observation, goal, ActionMode::Sample, rng);
      observation *= 0.99;
    }
    return actions;
  };
  episode(3);  // sizes the acting window
  const long before = allocations.load();
  Eigen::internal::set_is_malloc_allowed(false);
  episode(60);  // past the 50-observation history
  Eigen::internal::set_is_malloc_allowed(true);
  CHECK(allocations.load() == before);
}
}  // namespace

TEST_CASE("transformer policy: acting allocates nothing after the first episode") {
  namespace presets = nn::presets;
  check_acting_allocates_nothing<nn::TargetNetworkPolicy<nn::TransformerPolicy<float, LunarShapes, presets::Gated<true>>>>();
  check_acting_allocates_nothing<nn::TransformerPolicy<float, LunarShapes, presets::FullS<false>>>();
  check_acting_allocates_nothing<nn::TransformerPolicy<float, LunarShapes, presets::Constrained<false>>>();
}
