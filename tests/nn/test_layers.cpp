#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <type_traits>
#include <vector>

#include "../gradient_check.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/bf16_inference.hpp"
#include "gcrl/nn/int8_inference.hpp"
#include "gcrl/nn/linear.hpp"
#include "gcrl/nn/losses.hpp"
#include "gcrl/nn/mlp.hpp"
#include "gcrl/nn/mlp_policy.hpp"

using namespace gcrl;
using namespace gcrl::nn;

namespace {

template <int D>
Rows<double, D> random_rows(int rows, Rng& rng) {
  Rows<double, D> x(rows, D);
  for (int i = 0; i < x.size(); ++i) x.data()[i] = rng.normal();
  return x;
}

// A fixed random projection makes a scalar loss out of any output: L = Σ y ⊙ r.
template <int D>
double project(const Rows<double, D>& y, const Rows<double, D>& r) {
  return (y.array() * r.array()).sum();
}

}  // namespace

TEST_CASE("Linear: forward is x·Wᵀ + b and gradients match finite differences") {
  Rng rng(1);
  ParameterArena<double> arena(Linear<double, 5, 3>::arena_size);
  Linear<double, 5, 3> layer(arena, "fc");
  layer.init_default(rng);
  auto x = random_rows<5>(7, rng);
  auto r = random_rows<3>(7, rng);
  Rows<double, 3> y;
  layer.forward(x, y);
  for (int b = 0; b < 7; ++b)
    for (int o = 0; o < 3; ++o) {
      double expected = layer.bias[o];
      for (int i = 0; i < 5; ++i) expected += x(b, i) * layer.weight(o, i);
      CHECK(y(b, o) == doctest::Approx(expected).epsilon(1e-12));
    }
  Rows<double, 5> dx;
  arena.zero_grad();
  layer.backward(x, r, &dx);
  auto loss = [&] {
    Rows<double, 3> out;
    layer.forward(x, out);
    return project(out, r);
  };
  testing::check_arena_gradients(arena, loss);
  std::span<double> xs(x.data(), std::size_t(x.size()));
  CHECK(testing::max_gradient_error(xs, std::span<const double>(dx.data(), std::size_t(dx.size())), loss) < 1e-6);
}

TEST_CASE("Linear: bounds of PyTorch's default initialisation") {
  Rng rng(2);
  ParameterArena<double> arena(Linear<double, 16, 8>::arena_size);
  Linear<double, 16, 8> layer(arena, "fc");
  layer.init_default(rng);
  CHECK(layer.weight.cwiseAbs().maxCoeff() <= 0.25);
  CHECK(layer.weight.cwiseAbs().maxCoeff() > 0.2);
  CHECK(arena.find("fc.weight")->shape == std::vector<std::int64_t>{8, 16});
  CHECK(arena.find("fc.bias")->shape == std::vector<std::int64_t>{8});
}

TEST_CASE("ReLU and Tanh: backward matches finite differences") {
  Rng rng(3);
  auto x = random_rows<6>(5, rng);
  auto r = random_rows<6>(5, rng);
  auto check = [&]<class Act>(Act) {
    INFO("activation ", std::string(Act::name));
    Rows<double, 6> y, dx;
    Act::forward(x, y);
    Act::backward(y, r, dx);
    auto loss = [&] {
      Rows<double, 6> out;
      Act::forward(x, out);
      return project(out, r);
    };
    std::span<double> xs(x.data(), std::size_t(x.size()));
    CHECK(testing::max_gradient_error(xs, std::span<const double>(dx.data(), std::size_t(dx.size())), loss) < 1e-6);
  };
  check(ReLU{});
  check(Tanh{});
  Rows<double, 6> y;
  ReLU::forward(x, y);
  CHECK(y.minCoeff() >= 0.0);
  Tanh::forward(x, y);
  CHECK(y.cwiseAbs().maxCoeff() < 1.0);
}

TEST_CASE("Mlp: whole-network gradients, parameters and input, for ReLU and Tanh") {
  Rng rng(4);
  auto check = [&]<class Act>(Act) {
    using Net = Mlp<double, Act, 4, 16, 8, 3>;
    ParameterArena<double> arena(Net::arena_size);
    Net net(arena, "net");
    net.init_default(rng);
    CHECK(arena.tensors().size() == 6);
    CHECK(arena.tensors()[2].name == "net.2.weight");
    CHECK(arena.parameter_count() == 4 * 16 + 16 + 16 * 8 + 8 + 8 * 3 + 3);
    auto x = random_rows<4>(9, rng);
    auto r = random_rows<3>(9, rng);
    typename Net::Workspace ws;
    net.forward(x, ws);
    arena.zero_grad();
    Rows<double, 4> dx;
    net.backward(x, r, ws, &dx);
    auto loss = [&] {
      typename Net::Workspace scratch;
      return project(net.forward(x, scratch), r);
    };
    testing::check_arena_gradients(arena, loss);
    std::span<double> xs(x.data(), std::size_t(x.size()));
    CHECK(testing::max_gradient_error(xs, std::span<const double>(dx.data(), std::size_t(dx.size())), loss) < 1e-6);
  };
  check(ReLU{});
  check(Tanh{});
}

TEST_CASE("softmax cross-entropy: value and gradient") {
  Rng rng(5);
  auto logits = random_rows<4>(6, rng);
  std::vector<int> targets{0, 1, 2, 3, 1, 2};
  Rows<double, 4> grad;
  const double loss = softmax_cross_entropy<double, 4>(logits, targets, grad);
  double expected = 0;
  for (int b = 0; b < 6; ++b) expected += -(logits(b, targets[b]) - std::log(logits.row(b).array().exp().sum()));
  CHECK(loss == doctest::Approx(expected / 6).epsilon(1e-12));
  auto f = [&] {
    Rows<double, 4> g;
    return softmax_cross_entropy<double, 4>(logits, targets, g);
  };
  std::span<double> xs(logits.data(), std::size_t(logits.size()));
  CHECK(testing::max_gradient_error(xs, std::span<const double>(grad.data(), std::size_t(grad.size())), f) < 1e-6);
  // Shifting every logit of a row changes nothing (the max-subtraction keeps it stable).
  Rows<double, 4> shifted = logits.array() + 1000.0;
  CHECK(softmax_cross_entropy<double, 4>(shifted, targets, grad) == doctest::Approx(loss).epsilon(1e-9));
}

TEST_CASE("mean squared error: value and gradient") {
  Rng rng(6);
  auto p = random_rows<3>(4, rng);
  auto t = random_rows<3>(4, rng);
  Rows<double, 3> grad;
  const double loss = mean_squared_error(p, t, grad);
  CHECK(loss == doctest::Approx((p - t).squaredNorm() / 12).epsilon(1e-12));
  auto f = [&] {
    Rows<double, 3> g;
    return mean_squared_error(p, t, g);
  };
  std::span<double> xs(p.data(), std::size_t(p.size()));
  CHECK(testing::max_gradient_error(xs, std::span<const double>(grad.data(), std::size_t(grad.size())), f) < 1e-6);
}

// The opt-in reduced-precision acting copies (gcrl/nn/bf16_inference.hpp, int8_inference.hpp)
// against fp32: the logit error stays within a few roundings of the logits' scale (bf16: 2⁻⁸,
// int8: 1/255 of each layer's largest activation and 1/127 of each row's largest weight), and
// the greedy action agrees wherever the fp32 logits are not nearly tied.
template <template <class> class Actor>
void check_acting_copy(const char* name, double error_bound, double tie_margin) {
  auto check = [&](auto policy_tag, int seed) {
    using Policy = typename decltype(policy_tag)::type;
    Rng rng{std::uint64_t(seed)};
    Policy policy(rng);
    Actor<Policy> actor(policy);
    Vec<double, Policy::obs_dim> observation;
    Vec<double, Policy::goal_dim> goal;
    auto randomize = [&] {
      for (int i = 0; i < Policy::obs_dim; ++i) observation[i] = 2.0 * rng.normal();
      for (int i = 0; i < Policy::goal_dim; ++i) goal[i] = 2.0 * rng.normal();
    };
    auto compare = [&](int samples) {
      double worst = 0;  // |Δlogit| / (max |logit| + 1)
      int agree = 0, clear = 0, clear_agree = 0;
      for (int n = 0; n < samples; ++n) {
        randomize();
        const typename Policy::Logits exact = policy.logits(observation, goal);
        const typename Policy::Logits approx = actor.logits(observation, goal);
        const double scale = exact.cwiseAbs().maxCoeff() + 1.0;
        worst = std::max(worst, double((approx - exact).cwiseAbs().maxCoeff()) / scale);
        int best = 0, best_approx = 0;
        exact.maxCoeff(&best);
        approx.maxCoeff(&best_approx);
        agree += best == best_approx;
        typename Policy::Logits others = exact;
        others[best] = -1e30f;
        if (exact[best] - others.maxCoeff() > tie_margin * scale) {  // not a near tie
          ++clear;
          clear_agree += best == best_approx;
        }
      }
      MESSAGE(std::string(name) << " worst relative logit error " << worst << ", argmax agreement " << agree << "/" << samples);
      CHECK(worst < error_bound);
      CHECK(agree >= samples * 95 / 100);
      CHECK(clear_agree == clear);
    };
    compare(500);
    // New weights reach the copy only through sync().
    policy.network().template layer<Policy::Network::num_layers - 1>().bias[3] += 1000.0f;
    randomize();
    const float stale_logit = actor.logits(observation, goal)[3];
    CHECK(policy.logits(observation, goal)[3] - stale_logit > 900.0f);  // the copy has not seen it yet
    actor.sync(policy);
    int fresh = 0;
    actor.logits(observation, goal).maxCoeff(&fresh);
    CHECK(fresh == 3);
    compare(100);
  };
  check(std::type_identity<MlpPolicy<float, 4, 4, 9, 400, 400>>{}, 1);
  check(std::type_identity<MlpPolicy<float, 8, 8, 9, 400, 400>>{}, 2);
  check(std::type_identity<MlpPolicy<float, 2, 2, 9, 400, 300>>{}, 3);
  // Odd widths: an odd input count, output groups of 2 + 1 blocks, a single-block layer.
  check(std::type_identity<MlpPolicy<float, 3, 2, 5, 37, 21>>{}, 4);
}

TEST_CASE("MlpPolicy: logits toward another goal are those of the last observation with that goal") {
  using Policy = MlpPolicy<float, 3, 2, 5, 16, 16>;
  Rng rng(8);
  Policy policy(rng);
  const Vec<double, 3> observation(0.2, -0.4, 0.9);
  const Vec<double, 2> goal(0.5, 0.1), other_goal(-0.3, 0.8);
  CHECK_THROWS_AS(policy.logits_with_goal(other_goal), Error);  // no observation yet
  const RowVec<float, 5> expected = policy.logits(observation, other_goal);
  const RowVec<float, 5> toward_goal = policy.logits(observation, goal);
  CHECK((toward_goal - expected).cwiseAbs().maxCoeff() > 1e-4f);  // the goal matters
  const RowVec<float, 5> swapped = policy.logits_with_goal(other_goal);
  CHECK(swapped == expected);
}

TEST_CASE("MlpPolicy on two threads: the batch split in halves gives one thread's loss and gradients") {
  using Policy = MlpPolicy<float, 4, 4, 9, 400, 300>;
  Rng rng(31);
  Policy policy(rng);
  for (const int size : {256, 65, 63}) {  // halves; an odd split; too small to split (one thread's path)
    Policy::Batch batch;
    batch.resize(size, 1, false);
    for (int r = 0; r < size; ++r) {
      for (int i = 0; i < 4; ++i) batch.observations(r, i) = float(rng.normal());
      for (int i = 0; i < 4; ++i) batch.goals(r, i) = float(rng.normal());
      batch.actions[std::size_t(r)] = int(rng.below(9));
    }
    std::vector<float> grads[2];
    float losses[2];
    for (const int threads : {1, 2}) {
      set_num_threads(threads);
      policy.parameters().zero_grad();
      losses[threads - 1] = policy.accumulate_gradients(batch);
      grads[threads - 1].assign(policy.parameters().grads().begin(), policy.parameters().grads().end());
    }
    set_num_threads(1);
    CAPTURE(size);
    CHECK(losses[1] == doctest::Approx(losses[0]).epsilon(1e-6));
    float scale = 0, worst = 0;
    for (std::size_t i = 0; i < grads[0].size(); ++i) {
      scale = std::max(scale, std::abs(grads[0][i]));
      worst = std::max(worst, std::abs(grads[0][i] - grads[1][i]));
    }
    CHECK(scale > 0);
    CHECK(worst <= 1e-5f * scale);
    if (size < 2 * Policy::min_rows_per_half) CHECK(worst == 0);
  }
}

TEST_CASE("MlpPolicy: the batch's predicted actions are the argmax of each row's logits, on one thread or two") {
  using Policy = MlpPolicy<float, 4, 4, 9, 400, 300>;
  Rng rng(32);
  Policy policy(rng);
  const int size = 256;
  Policy::Batch batch;
  batch.resize(size, 1, false);
  PredictedActions<9> expected;
  for (int r = 0; r < size; ++r) {
    for (int i = 0; i < 4; ++i) batch.observations(r, i) = float(rng.normal());
    for (int i = 0; i < 4; ++i) batch.goals(r, i) = float(rng.normal());
    batch.actions[std::size_t(r)] = int(rng.below(9));
    expected.add(policy.logits(batch.observations.row(r), batch.goals.row(r)));
  }
  for (const int threads : {1, 2}) {
    set_num_threads(threads);
    policy.parameters().zero_grad();
    policy.accumulate_gradients(batch);
    const auto& predicted = policy.batch_predictions();
    CAPTURE(threads);
    CHECK(predicted.rows() == size);
    for (int a = 0; a < 9; ++a) CHECK(predicted.count(a) == expected.count(a));
  }
  set_num_threads(1);
  CHECK(expected.distinct() >= 2);
}

TEST_CASE("Bf16Actor: logits close to fp32, greedy actions agree, sync picks up new weights") {
  check_acting_copy<Bf16Actor>("bf16", 0.01, 0.02);  // measured: worst error ≤ 0.0026
}

TEST_CASE("Int8Actor: logits close to fp32, greedy actions agree, sync picks up new weights") {
  check_acting_copy<Int8Actor>("int8", 0.01, 0.02);  // measured: worst error ≤ 0.0047
}
