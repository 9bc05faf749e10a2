// Discretized<Env, Bins>: the index-to-action mapping and the forwarded goal interface.
#include <doctest/doctest.h>

#include <cmath>
#include <set>
#include <string>
#include <vector>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/environment.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/point_mass.hpp"

namespace {

using gcrl::Rng;
using gcrl::env::Discretized;

// A goal-less continuous environment with N action dimensions that records its last action.
template <int N>
struct ActionRecorder {
  static constexpr int obs_dim = N;
  static constexpr int action_dim = N;
  static constexpr double action_low = -1.0;
  static constexpr double action_high = 1.0;
  using Observation = gcrl::Vec<double, N>;
  using Action = gcrl::Vec<double, N>;

  Observation reset(Rng&) { return Observation::Zero(); }
  gcrl::env::StepResult<Observation> step(const Action& action) { return {action, 0.0, false, false}; }
};

// A box other than [-1, 1], to check the linspace mapping.
struct WideBox : ActionRecorder<1> {
  static constexpr double action_low = -2.0;
  static constexpr double action_high = 6.0;
};

template <int N>
void check_bijection() {
  using D = Discretized<ActionRecorder<N>>;
  static_assert(D::num_actions == static_cast<int>(gcrl::env::detail::integer_power(3, N)));
  D env;
  std::set<std::vector<double>> seen;
  for (int a = 0; a < D::num_actions; ++a) {
    const auto action = env.step(a).observation;
    CHECK(action == D::continuous_action(a));
    std::vector<double> values(action.data(), action.data() + N);
    for (double v : values) CHECK((v == -1.0 || v == 0.0 || v == 1.0));
    // Digit d of the index drives dimension d.
    int rest = a;
    for (int d = 0; d < N; ++d, rest /= 3) CHECK(values[d] == static_cast<double>(rest % 3) - 1.0);
    seen.insert(values);
  }
  CHECK(static_cast<int>(seen.size()) == D::num_actions);  // injective onto a set of 3^N
}

}  // namespace

TEST_CASE("discretized: concepts") {
  using Rooms = gcrl::env::PointMass<gcrl::env::Layout::Rooms>;
  using DiscreteRooms = Discretized<Rooms>;
  static_assert(gcrl::env::DiscreteGoalEnv<DiscreteRooms>);
  static_assert(!gcrl::env::ContinuousActions<DiscreteRooms>);
  static_assert(DiscreteRooms::num_actions == 9);
  static_assert(DiscreteRooms::obs_dim == 2 && DiscreteRooms::goal_dim == 2);
  static_assert(DiscreteRooms::success_threshold == Rooms::success_threshold);
  static_assert(std::same_as<DiscreteRooms::Goal, Rooms::Goal>);
  static_assert(std::same_as<DiscreteRooms::Action, int>);

  using Plain = Discretized<ActionRecorder<2>>;
  static_assert(gcrl::env::Environment<Plain>);
  static_assert(gcrl::env::DiscreteActions<Plain>);
  static_assert(!gcrl::env::GoalEnv<Plain>);
  static_assert(Discretized<ActionRecorder<3>, 5>::num_actions == 125);
  CHECK(std::string(DiscreteRooms().name()) == "pointmass-rooms");
}

TEST_CASE("discretized: the mapping is a bijection onto {-1, 0, 1}^n") {
  check_bijection<1>();
  check_bijection<2>();
  check_bijection<3>();
}

TEST_CASE("discretized: two dimensions follow the reference order (lin[i % 3], lin[i / 3])") {
  using D = Discretized<ActionRecorder<2>>;
  const double lin[3] = {-1.0, 0.0, 1.0};
  for (int i = 0; i < 9; ++i) {
    CHECK(D::continuous_action(i).x() == lin[i % 3]);
    CHECK(D::continuous_action(i).y() == lin[i / 3]);
  }
  CHECK(D::continuous_action(4).isZero());  // the centre index is "no force"
}

TEST_CASE("discretized: levels are linspace(low, high, Bins)") {
  using Five = Discretized<WideBox, 5>;
  const double expected[5] = {-2.0, 0.0, 2.0, 4.0, 6.0};
  for (int a = 0; a < 5; ++a) CHECK(Five::continuous_action(a).x() == doctest::Approx(expected[a]));
  CHECK(Five::continuous_action(4).x() == 6.0);  // exact at the top end
  using Two = Discretized<WideBox, 2>;
  CHECK(Two::continuous_action(0).x() == -2.0);
  CHECK(Two::continuous_action(1).x() == 6.0);
}

TEST_CASE("discretized: forwards reset, step, goals and the inner environment") {
  using Rooms = gcrl::env::PointMass<gcrl::env::Layout::Rooms>;
  Discretized<Rooms> wrapped;
  Rooms bare;
  Rng rng_wrapped(3), rng_bare(3);
  CHECK(wrapped.reset(rng_wrapped) == bare.reset(rng_bare));
  CHECK(wrapped.sample_goal(rng_wrapped) == bare.sample_goal(rng_bare));
  Rng actions(9);
  for (int t = 0; t < 100; ++t) {
    const int a = static_cast<int>(actions.below(9));
    const auto wrapped_step = wrapped.step(a);
    const auto bare_step = bare.step(Discretized<Rooms>::continuous_action(a));
    CHECK(wrapped_step.observation == bare_step.observation);
    CHECK(wrapped_step.reward == bare_step.reward);
  }
  CHECK(wrapped.inner().state() == bare.state());
  const gcrl::Vec<double, 2> obs(0.1, 0.2), goal(0.4, 0.6);
  CHECK(Discretized<Rooms>::achieved_goal(obs) == Rooms::achieved_goal(obs));
  CHECK(Discretized<Rooms>::goal_distance(obs, goal) == doctest::Approx(0.5));
}
