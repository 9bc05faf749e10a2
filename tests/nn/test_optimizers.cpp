#include <doctest/doctest.h>

#include <cmath>

#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/ema.hpp"
#include "gcrl/nn/gradient_clipping.hpp"

using namespace gcrl;
using namespace gcrl::nn;

namespace {
ParameterArena<double> two_parameters(double a, double b) {
  ParameterArena<double> arena(ParameterArena<double>::footprint(2));
  auto slice = arena.take("p", {2});
  slice.value[0] = a;
  slice.value[1] = b;
  return arena;
}
}  // namespace

TEST_CASE("Adam: two steps by hand") {
  auto arena = two_parameters(1.0, -2.0);
  Adam<double> adam(arena, {0.1, 0.9, 0.999, 1e-8, 0.0});
  arena.grads()[0] = 0.5;
  arena.grads()[1] = 0.0;
  adam.step(arena);
  // m = 0.05, v = 0.00025, m̂ = 0.5, v̂ = 0.25: p = 1 − 0.1·0.5/(0.5 + 1e-8)
  CHECK(arena.values()[0] == doctest::Approx(1.0 - 0.1 * 0.5 / (0.5 + 1e-8)).epsilon(1e-14));
  CHECK(arena.values()[1] == -2.0);  // zero gradient, zero moments: no move
  arena.grads()[0] = -1.0;
  adam.step(arena);
  const double m = 0.9 * 0.05 + 0.1 * -1.0, v = 0.999 * 0.00025 + 0.001 * 1.0;
  const double m_hat = m / (1 - 0.81), v_hat_root = std::sqrt(v) / std::sqrt(1 - 0.999 * 0.999);
  CHECK(arena.values()[0] == doctest::Approx(1.0 - 0.1 * 0.5 / (0.5 + 1e-8) - 0.1 * m_hat / (v_hat_root + 1e-8)).epsilon(1e-12));
  CHECK(adam.steps() == 2);
}

TEST_CASE("Adam's coupled L2 decay vs AdamW's decoupled decay") {
  auto coupled = two_parameters(2.0, 0.0);
  auto decoupled = two_parameters(2.0, 0.0);
  Adam<double> adam(coupled, {0.01, 0.9, 0.999, 1e-8, 0.5});
  AdamW<double> adamw(decoupled, {0.01, 0.9, 0.999, 1e-8, 0.5});
  coupled.grads()[0] = decoupled.grads()[0] = 0.3;
  adam.step(coupled);
  adamw.step(decoupled);
  // Adam: g' = 0.3 + 0.5·2 = 1.3; the first step moves by lr·sign = 0.01 (m̂/sqrt(v̂) = 1).
  CHECK(coupled.values()[0] == doctest::Approx(2.0 - 0.01 * 1.3 / (1.3 + 1e-8)).epsilon(1e-13));
  // AdamW: p·(1 − lr·wd) first, then the plain Adam step on g = 0.3.
  CHECK(decoupled.values()[0] == doctest::Approx(2.0 * (1 - 0.01 * 0.5) - 0.01 * 0.3 / (0.3 + 1e-8)).epsilon(1e-13));
  // AdamW decays even a parameter whose gradient is zero; Adam's L2 on a zero parameter does nothing.
  CHECK(decoupled.values()[1] == 0.0);
  CHECK_THROWS_AS(Adam<double>(coupled, {0.1, 1.0, 0.999, 1e-8, 0}), gcrl::Error);
}

TEST_CASE("global gradient-norm clipping") {
  auto arena = two_parameters(0, 0);
  arena.grads()[0] = 3.0;
  arena.grads()[1] = 4.0;
  CHECK(clip_gradient_norm(arena, 10.0) == doctest::Approx(5.0));
  CHECK(arena.grads()[0] == 3.0);  // under the limit: untouched
  CHECK(clip_gradient_norm(arena, 1.0) == doctest::Approx(5.0));
  CHECK(arena.grads()[0] == doctest::Approx(3.0 / (5.0 + 1e-6)));
  CHECK(arena.grads()[1] == doctest::Approx(4.0 / (5.0 + 1e-6)));
}

TEST_CASE("EMA update of a target copy") {
  auto target = two_parameters(1.0, 1.0);
  auto online = two_parameters(3.0, -1.0);
  ema_update(target, online, 0.99);
  CHECK(target.values()[0] == doctest::Approx(0.99 * 1.0 + 0.01 * 3.0));
  CHECK(target.values()[1] == doctest::Approx(0.99 * 1.0 - 0.01));
  ParameterArena<double> other(ParameterArena<double>::footprint(3));
  other.take("q", {3});
  CHECK_THROWS_AS(ema_update(target, other, 0.5), gcrl::Error);
}
