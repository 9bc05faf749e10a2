// Learning-rate schedules (gcrl/nn/lr_schedule.hpp): values at known points, PyTorch's
// schedulers (scripts/make_fusion_fixtures), invalid configurations, and use with Adam/AdamW.
#include <doctest/doctest.h>

#include <cmath>
#include <numbers>
#include <string>

#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/lr_schedule.hpp"

using namespace gcrl;
using namespace gcrl::nn;

static_assert(LearningRateSchedule<ConstantLearningRate>);
static_assert(LearningRateSchedule<LinearWarmup>);
static_assert(LearningRateSchedule<CosineDecay>);
static_assert(!LearningRateSchedule<AdamConfig>);

namespace {
const std::string fixtures = GCRL_FIXTURE_DIR;
}

TEST_CASE("constant schedule") {
  const ConstantLearningRate schedule{5e-4};
  CHECK(schedule(0) == 5e-4);
  CHECK(schedule(123456) == 5e-4);
}

TEST_CASE("linear warm-up: the Decision Transformer's lr·min((step + 1)/W, 1)") {
  const LinearWarmup schedule{1e-4, 10000};
  CHECK(schedule(0) == doctest::Approx(1e-8).epsilon(1e-12));     // first update: lr/W
  CHECK(schedule(4999) == doctest::Approx(0.5e-4).epsilon(1e-12));  // halfway
  CHECK(schedule(9999) == doctest::Approx(1e-4).epsilon(1e-12));    // last warm-up update: full rate
  CHECK(schedule(10000) == 1e-4);
  CHECK(schedule(1000000) == 1e-4);
  CHECK(LinearWarmup{3e-4, 0}(0) == 3e-4);  // no warm-up
}

TEST_CASE("cosine decay: warm-up, halfway, floor") {
  SUBCASE("without warm-up") {
    const CosineDecay schedule{1e-3, 1000, 0, 1e-5};
    CHECK(schedule(0) == doctest::Approx(1e-3).epsilon(1e-12));
    CHECK(schedule(500) == doctest::Approx((1e-3 + 1e-5) / 2).epsilon(1e-12));  // halfway: mean of peak and floor
    CHECK(schedule(250) == doctest::Approx(1e-5 + (1e-3 - 1e-5) * (1 + std::cos(std::numbers::pi / 4)) / 2).epsilon(1e-12));
    CHECK(schedule(999) > 1e-5);
    CHECK(schedule(1000) == 1e-5);  // the floor from total_steps on
    CHECK(schedule(5000) == 1e-5);
  }
  SUBCASE("with warm-up") {
    const CosineDecay schedule{2e-3, 1100, 100, 0.0};
    CHECK(schedule(0) == doctest::Approx(2e-5).epsilon(1e-12));
    CHECK(schedule(49) == doctest::Approx(1e-3).epsilon(1e-12));
    CHECK(schedule(99) == doctest::Approx(2e-3).epsilon(1e-12));
    CHECK(schedule(100) == doctest::Approx(2e-3).epsilon(1e-12));  // the cosine starts at the peak
    CHECK(schedule(600) == doctest::Approx(1e-3).epsilon(1e-12));  // halfway through the decay
    CHECK(schedule(1100) == 0.0);
  }
  SUBCASE("monotone after the warm-up") {
    const CosineDecay schedule{1e-3, 300, 30, 1e-4};
    for (std::int64_t step = 31; step <= 300; ++step) REQUIRE(schedule(step) <= schedule(step - 1));
  }
}

TEST_CASE("golden PyTorch: LambdaLR warm-up and CosineAnnealingLR, step by step") {
  auto file = SafetensorsFile::load(fixtures + "/lr_schedules.safetensors");
  const auto warmup = file.read_vector<double>("lr.linear_warmup");
  const auto cosine = file.read_vector<double>("lr.cosine");
  const LinearWarmup warmup_schedule{1e-3, 10};
  const CosineDecay cosine_schedule{1e-3, 30, 0, 1e-4};  // CosineAnnealingLR(T_max 30, eta_min 1e-4)
  REQUIRE(warmup.size() == 40);
  for (std::size_t step = 0; step < warmup.size(); ++step) {
    INFO("step ", step);
    CHECK(warmup_schedule(std::int64_t(step)) == doctest::Approx(warmup[step]).epsilon(1e-12));
    // Past T_max PyTorch's cosine climbs back up (a period of 2·T_max); ours holds the floor.
    if (step <= 30) CHECK(cosine_schedule(std::int64_t(step)) == doctest::Approx(cosine[step]).epsilon(1e-12));
  }
  file.require_all_consumed();
}

TEST_CASE("invalid schedules are refused with gcrl::Error") {
  auto arena = ParameterArena<double>(ParameterArena<double>::footprint(1));
  arena.take("p", {1});
  Adam<double> adam(arena, {});
  CHECK_THROWS_AS(apply_learning_rate(adam, CosineDecay{1e-3, 100, 100, 0.0}), Error);  // no decay steps
  CHECK_THROWS_AS(apply_learning_rate(adam, CosineDecay{1e-3, 100, 10, 1e-2}), Error);  // floor above the peak
  CHECK_THROWS_AS(apply_learning_rate(adam, LinearWarmup{1e-3, -1}), Error);
  CHECK_THROWS_AS(apply_learning_rate(adam, ConstantLearningRate{-1.0}), Error);
  CHECK_NOTHROW(apply_learning_rate(adam, CosineDecay{1e-3, 100, 10, 1e-4}));
}

TEST_CASE("apply_learning_rate drives Adam and AdamW by their step count") {
  auto make_arena = [] {
    ParameterArena<double> arena(ParameterArena<double>::footprint(1));
    auto slice = arena.take("p", {1});
    slice.value[0] = 1.0;
    return arena;
  };
  auto arena = make_arena();
  AdamW<double> adamw(arena, adamw_defaults(1.0));
  const LinearWarmup schedule{1e-2, 4};
  for (int step = 0; step < 6; ++step) {
    const double before = arena.values()[0];
    arena.grads()[0] = 0.5;
    const double lr = apply_learning_rate(adamw, schedule);
    CHECK(lr == doctest::Approx(1e-2 * std::min((step + 1) / 4.0, 1.0)).epsilon(1e-14));
    CHECK(adamw.config().learning_rate == lr);
    adamw.step(arena);
    // A constant gradient makes m̂/sqrt(v̂) = 1: after the decay p·(1 − lr·wd) each update moves lr·g/(|g| + ε).
    const double expected = before * (1 - lr * 1e-2) - lr * 0.5 / (0.5 + 1e-8);
    CHECK(arena.values()[0] == doctest::Approx(expected).epsilon(1e-12));
  }
  // A resumed optimizer (steps restored) continues on the same curve.
  auto resumed_arena = make_arena();
  Adam<double> resumed(resumed_arena, {});
  resumed.set_steps(adamw.steps());
  CHECK(apply_learning_rate(resumed, CosineDecay{1e-3, 10, 2, 0.0}) == doctest::Approx(1e-3 * 0.5 * (1 + std::cos(std::numbers::pi * 4 / 8))));
}
