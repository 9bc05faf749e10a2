// Gated goal fusion (gcrl/nn/gated_fusion.hpp): tensor names and counts, finite-difference
// gradients in double for both forms (one and several goal tokens, one and two heads), the
// single-key fast path against the general attention path (with and without dropout), and
// golden values from PyTorch (scripts/make_gated_fusion_fixtures).
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <span>
#include <string>
#include <vector>

#include "../golden_check.hpp"
#include "../gradient_check.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/gated_fusion.hpp"
#include "gcrl/nn/goal_fusion.hpp"

using namespace gcrl;
using namespace gcrl::nn;

static_assert(GoalFusion<GatedFusion<float, 8>>);
static_assert(GoalFusion<GatedFusion<double, 8, 2>>);
static_assert(GoalFusion<GatedFusion<float, 128, 4, GatedFusionForm::Plain>>);
static_assert(GoalFusion<GatedFusion<double, 4, 1, GatedFusionForm::Plain>>);

namespace {

template <class S, int D>
Rows<S, D> random_rows(int rows, Rng& rng) {
  Rows<S, D> x(rows, D);
  for (Eigen::Index i = 0; i < x.size(); ++i) x.data()[i] = S(rng.normal());
  return x;
}

template <int D>
std::span<double> span_of(Rows<double, D>& m) {
  return {m.data(), std::size_t(m.size())};
}
template <int D>
std::span<const double> cspan_of(const Rows<double, D>& m) {
  return {m.data(), std::size_t(m.size())};
}

// Gradients of L = Σ out ⊙ R w.r.t. every parameter, the tokens and the goal tokens.
template <class Fusion>
void check_gradients(Fusion& fusion, ParameterArena<double>& arena, int batch, int steps, int goal_tokens,
                     Rng& rng) {
  constexpr int D = Fusion::d_model;
  auto tokens = random_rows<double, D>(batch * steps, rng);
  auto goal = random_rows<double, D>(batch * goal_tokens, rng);
  auto upstream = random_rows<double, D>(batch * steps, rng);
  typename Fusion::Workspace ws;
  Rows<double, D> out, dtokens, dgoal;
  fusion.forward(tokens, goal, batch, steps, out, ws);
  arena.zero_grad();
  fusion.backward(tokens, goal, upstream, ws, &dtokens, &dgoal);
  auto loss = [&] {
    typename Fusion::Workspace scratch;
    Rows<double, D> y;
    fusion.forward(tokens, goal, batch, steps, y, scratch);
    return (y.array() * upstream.array()).sum();
  };
  // The loss is smooth (sigmoid, softmax, LayerNorm): a step of 1e-5 keeps both the
  // truncation error (≈ step²) and the rounding of L (≈ 1e-16·|L| / step) near 1e-11.
  const double step = 1e-5;
  for (const auto& tensor : arena.tensors()) {
    INFO("tensor ", tensor.name);
    auto values = arena.value_of(tensor);
    auto grads = arena.grad_of(tensor);
    if (tensor.name.ends_with(".attn.in_proj_bias")) {
      // b_k shifts every score of a query by the same amount: softmax ignores it, so its
      // gradient is zero (and a finite difference only sees rounding). Check b_q and b_v.
      for (int i = D; i < 2 * D; ++i) CHECK(std::abs(grads[std::size_t(i)]) < 1e-12);
      CHECK(testing::max_gradient_error(values.subspan(0, D), grads.subspan(0, D), loss, 1, step) < 1e-6);
      CHECK(testing::max_gradient_error(values.subspan(2 * D), grads.subspan(2 * D), loss, 1, step) < 1e-6);
      continue;
    }
    const std::size_t stride = std::max<std::size_t>(1, tensor.size / 150);
    CHECK(testing::max_gradient_error(values, grads, loss, stride, step) < 1e-6);
  }
  CHECK(testing::max_gradient_error(span_of(tokens), cspan_of(dtokens), loss, 1, step) < 1e-6);
  CHECK(testing::max_gradient_error(span_of(goal), cspan_of(dgoal), loss, 1, step) < 1e-6);
  // Backward without the input gradients accumulates the same parameter gradients again.
  std::vector<double> first(arena.grads().begin(), arena.grads().end());
  fusion.backward(tokens, goal, upstream, ws, nullptr, nullptr);
  for (std::size_t i = 0; i < first.size(); ++i) REQUIRE(arena.grads()[i] == doctest::Approx(2 * first[i]));
}

template <class Fusion>
void check_layer_gradients(int batch, int steps, int goal_tokens, std::uint64_t seed,
                           GatedFusionPath path = GatedFusionPath::Auto) {
  ParameterArena<double> arena(Fusion::arena_size);
  Fusion fusion(arena, "fusion", 0.0);
  Rng rng(seed);
  fusion.init_default(rng);
  fusion.set_path(path);
  if (path != GatedFusionPath::Auto) REQUIRE(fusion.path_for(goal_tokens) == path);
  check_gradients(fusion, arena, batch, steps, goal_tokens, rng);
}

// Largest |a − b| over the largest |b| (0 when both are zero).
template <class S>
double relative_difference(std::span<const S> a, std::span<const S> b) {
  REQUIRE(a.size() == b.size());
  double diff = 0, scale = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    diff = std::max(diff, double(std::abs(a[i] - b[i])));
    scale = std::max(scale, double(std::abs(b[i])));
  }
  return scale == 0 ? diff : diff / scale;
}
template <class S, int D>
double relative_difference(const Rows<S, D>& a, const Rows<S, D>& b) {
  REQUIRE(a.rows() == b.rows());
  return relative_difference<S>({a.data(), std::size_t(a.size())}, {b.data(), std::size_t(b.size())});
}

// Forward + backward on the single-key or few-keys path and on the general attention path agree.
template <class Fusion>
void check_against_general(GatedFusionPath path, int goal_tokens, double dropout, double tolerance) {
  using S = typename Fusion::Scalar;
  constexpr int D = Fusion::d_model;
  ParameterArena<S> arena(Fusion::arena_size);
  Fusion fusion(arena, "fusion", dropout);
  Rng rng(31);
  fusion.init_default(rng);
  const int batch = 5, steps = 7;
  const auto tokens = random_rows<S, D>(batch * steps, rng);
  const auto goal = random_rows<S, D>(batch * goal_tokens, rng);
  const auto upstream = random_rows<S, D>(batch * steps, rng);
  struct Result {
    Rows<S, D> out, dtokens, dgoal;
    std::vector<S> grads;
  };
  auto run = [&](GatedFusionPath taken) {
    fusion.set_path(taken);
    REQUIRE(fusion.path_for(goal_tokens) == taken);
    fusion.dropout_rng() = Rng(77);  // the same dropout mask on both paths
    typename Fusion::Workspace ws;
    Result result;
    fusion.forward(tokens, goal, batch, steps, result.out, ws);
    arena.zero_grad();
    fusion.backward(tokens, goal, upstream, ws, &result.dtokens, &result.dgoal);
    result.grads.assign(arena.grads().begin(), arena.grads().end());
    return result;
  };
  const Result fast = run(path), general = run(GatedFusionPath::General);
  CHECK(relative_difference(fast.out, general.out) < tolerance);
  CHECK(relative_difference(fast.dtokens, general.dtokens) < tolerance);
  CHECK(relative_difference(fast.dgoal, general.dgoal) < tolerance);
  for (const auto& tensor : arena.tensors()) {
    INFO("tensor ", tensor.name);
    const std::span<const S> a(fast.grads.data() + tensor.offset, tensor.size);
    const std::span<const S> b(general.grads.data() + tensor.offset, tensor.size);
    if (goal_tokens == 1 && (tensor.name.ends_with("in_proj_weight") || tensor.name.ends_with("in_proj_bias"))) {
      // W_q, W_k (and b_q, b_k) get exactly zero on the fast path, rounding noise on the general one.
      const std::size_t qk = tensor.size / 3 * 2;
      for (std::size_t i = 0; i < qk; ++i) CHECK(a[i] == S(0));
      for (std::size_t i = 0; i < qk; ++i) CHECK(std::abs(b[i]) < S(100) * std::numeric_limits<S>::epsilon());
      CHECK(relative_difference(a.subspan(qk), b.subspan(qk)) < tolerance);
    } else if (tensor.name.ends_with("in_proj_bias")) {
      // b_k's gradient is zero (softmax ignores a shift of all scores) up to rounding: compare b_q, b_v.
      const std::size_t d = tensor.size / 3;
      CHECK(relative_difference(a.subspan(0, d), b.subspan(0, d)) < tolerance);
      CHECK(relative_difference(a.subspan(2 * d), b.subspan(2 * d)) < tolerance);
    } else {
      CHECK(relative_difference(a, b) < tolerance);
    }
  }
}

}  // namespace

TEST_CASE("gated fusion: tensors, names and the report's parameter count") {
  {
    using Layer = GatedFusion<double, 8>;
    ParameterArena<double> arena(Layer::arena_size);
    Layer fusion(arena, "gate");
    // The report's S-size fusion (d_model 8): 448 parameters (reference §2.2).
    CHECK(arena.parameter_count() == 448);
    std::vector<std::string> names;
    for (const auto& t : arena.tensors()) names.push_back(t.name);
    CHECK(names == std::vector<std::string>{"gate.attn.in_proj_weight", "gate.attn.in_proj_bias",
                                            "gate.attn.out_proj.weight", "gate.attn.out_proj.bias",
                                            "gate.norm.weight", "gate.norm.bias", "gate.gate_state.weight",
                                            "gate.gate_state.bias", "gate.gate_attended.weight",
                                            "gate.gate_attended.bias"});
    CHECK(arena.used() <= Layer::arena_size);
    // Initialisation: W_q, W_k, W_v ~ N(0, √(2/(d + d_k))) with d_k = d.
    Rng rng(1);
    fusion.init_default(rng);
    const auto& w = fusion.attention.in_proj_weight;
    const double mean = w.mean(), stddev = std::sqrt((w.array() - mean).square().mean());
    CHECK(stddev == doctest::Approx(std::sqrt(2.0 / 16)).epsilon(0.15));
    CHECK(fusion.norm.weight.isOnes());
  }
  {
    using Layer = GatedFusion<float, 128, 4, GatedFusionForm::Plain>;
    ParameterArena<float> arena(Layer::arena_size);
    Layer fusion(arena, "fusion");
    // torch_bench.py's GatedFusion(128): q, kv, o, W_l with biases, W_v without.
    CHECK(arena.parameter_count() == 3 * 128 * 128 + 3 * 128 + 2 * (128 * 128 + 128) + 128 * 128);
    CHECK(arena.tensors().back().name == "fusion.gate_attended.weight");
  }
}

TEST_CASE("gated fusion (report form): gradients match finite differences") {
  using Report1 = GatedFusion<double, 4>;
  using Report2 = GatedFusion<double, 4, 2>;
  constexpr auto general = GatedFusionPath::General, few_keys = GatedFusionPath::FewKeys;
  SUBCASE("one goal token, one head (the report)") { check_layer_gradients<Report1>(2, 3, 1, 41); }
  SUBCASE("one goal token, two heads") { check_layer_gradients<Report2>(2, 3, 1, 42); }
  SUBCASE("one goal token, general path") { check_layer_gradients<Report1>(2, 3, 1, 43, general); }
  SUBCASE("three goal tokens, one head, general path") { check_layer_gradients<Report1>(2, 3, 3, 44, general); }
  SUBCASE("three goal tokens, two heads, general path") { check_layer_gradients<Report2>(2, 3, 3, 45, general); }
  SUBCASE("three goal tokens, one head, few-keys path") { check_layer_gradients<Report1>(2, 3, 3, 46, few_keys); }
  SUBCASE("three goal tokens, two heads, few-keys path") { check_layer_gradients<Report2>(2, 3, 3, 47, few_keys); }
}

TEST_CASE("gated fusion (torch_bench form): gradients match finite differences") {
  using Plain1 = GatedFusion<double, 4, 1, GatedFusionForm::Plain>;
  using Plain2 = GatedFusion<double, 4, 2, GatedFusionForm::Plain>;
  constexpr auto general = GatedFusionPath::General, few_keys = GatedFusionPath::FewKeys;
  SUBCASE("one goal token, one head") { check_layer_gradients<Plain1>(2, 3, 1, 51); }
  SUBCASE("one goal token, two heads, general path") { check_layer_gradients<Plain2>(2, 3, 1, 52, general); }
  SUBCASE("four goal tokens, one head, general path") { check_layer_gradients<Plain1>(2, 3, 4, 53, general); }
  SUBCASE("four goal tokens, two heads, general path") { check_layer_gradients<Plain2>(2, 3, 4, 54, general); }
  SUBCASE("four goal tokens, one head, few-keys path") { check_layer_gradients<Plain1>(2, 3, 4, 55, few_keys); }
  SUBCASE("two goal tokens, two heads, few-keys path") { check_layer_gradients<Plain2>(2, 3, 2, 56, few_keys); }
}

TEST_CASE("gated fusion: the single-key and few-keys paths equal the general attention path") {
  constexpr auto single = GatedFusionPath::SingleKey, few = GatedFusionPath::FewKeys;
  using Plain128 = GatedFusion<float, 128, 4, GatedFusionForm::Plain>;
  SUBCASE("report form, double, dropout off") { check_against_general<GatedFusion<double, 8, 2>>(single, 1, 0.0, 1e-12); }
  SUBCASE("report form, double, dropout 0.1 in training (same mask)") {
    check_against_general<GatedFusion<double, 8>>(single, 1, 0.1, 1e-12);
    check_against_general<GatedFusion<double, 8, 2>>(few, 3, 0.1, 1e-12);
  }
  SUBCASE("report form, float, d_model 128") {
    check_against_general<GatedFusion<float, 128>>(single, 1, 0.1, 2e-5);
    check_against_general<GatedFusion<float, 128>>(few, 4, 0.1, 2e-5);
  }
  SUBCASE("torch_bench form, float, d_model 128, 4 heads") {
    check_against_general<Plain128>(single, 1, 0.0, 2e-5);
    check_against_general<Plain128>(few, 4, 0.0, 2e-5);
  }
}

TEST_CASE("gated fusion: dropout acts in training only; workspaces are reused") {
  using Layer = GatedFusion<float, 16>;
  ParameterArena<float> arena(Layer::arena_size);
  Layer fusion(arena, "fusion", 0.5);
  Rng rng(61);
  fusion.init_default(rng);
  const auto tokens = random_rows<float, 16>(3 * 4, rng);
  const auto goal = random_rows<float, 16>(3, rng);
  Layer::Workspace ws;
  Rows<float, 16> train_a, train_b, eval_a, eval_b, dtokens, dgoal;
  fusion.forward(tokens, goal, 3, 4, train_a, ws);
  fusion.forward(tokens, goal, 3, 4, train_b, ws);
  CHECK(relative_difference(train_a, train_b) > 1e-3);  // a new mask each call
  fusion.set_training(false);
  fusion.forward(tokens, goal, 3, 4, eval_a, ws);
  fusion.backward(tokens, goal, eval_a, ws, &dtokens, &dgoal);
  const float* pointers[3] = {eval_a.data(), dtokens.data(), dgoal.data()};
  fusion.forward(tokens, goal, 3, 4, eval_b, ws);
  CHECK(eval_a == eval_b);
  fusion.forward(tokens, goal, 3, 4, eval_a, ws);
  fusion.backward(tokens, goal, eval_a, ws, &dtokens, &dgoal);
  CHECK(eval_a.data() == pointers[0]);
  CHECK(dtokens.data() == pointers[1]);
  CHECK(dgoal.data() == pointers[2]);
}

namespace {
// Loads a fixture's weights and inputs, runs forward and backward in float (evaluation
// mode) and compares the output and every gradient with PyTorch's.
template <class Fusion>
void check_gated_fixture(const std::string& file_name, GatedFusionPath path) {
  constexpr int D = Fusion::d_model;
  auto file = SafetensorsFile::load(std::string(GCRL_FIXTURE_DIR) + "/" + file_name);
  const int batch = std::stoi(file.metadata("batch")), steps = std::stoi(file.metadata("steps"));
  REQUIRE(std::stoi(file.metadata("d_model")) == D);
  REQUIRE(std::stoi(file.metadata("heads")) == Fusion::heads);
  ParameterArena<float> arena(Fusion::arena_size);
  Fusion fusion(arena, "fusion");
  fusion.set_training(false);
  fusion.set_path(path);
  commit_parameters(arena, stage_parameters(file, arena));
  const auto tokens = testing::read_rows<float, D>(file, "input.tokens");
  const auto goal = testing::read_rows<float, D>(file, "input.goal");
  const auto upstream = testing::read_rows<float, D>(file, "input.output_grad");
  typename Fusion::Workspace ws;
  Rows<float, D> out, dtokens, dgoal;
  fusion.forward(tokens, goal, batch, steps, out, ws);
  REQUIRE(ws.path == fusion.path_for(int(goal.rows()) / batch));
  testing::check_close(out, file.read_vector<float>("output.tokens"), "output");
  arena.zero_grad();
  fusion.backward(tokens, goal, upstream, ws, &dtokens, &dgoal);
  testing::check_close(dtokens, file.read_vector<float>("grad.tokens"), "d tokens");
  testing::check_close(dgoal, file.read_vector<float>("grad.goal"), "d goal");
  for (const auto& tensor : arena.tensors()) {
    const auto expected = file.read_vector<float>("grad." + tensor.name);
    const auto actual = arena.grad_of(tensor);
    if (tensor.name.ends_with("in_proj_weight") || tensor.name.ends_with("in_proj_bias")) {
      // The W_q, W_k (b_q, b_k) part is zero with one key and rounding-sized in b_k: compare it in absolute terms.
      const std::size_t qk = tensor.size / 3 * 2;
      float scale = 0;
      for (float e : expected) scale = std::max(scale, std::abs(e));
      bool zero_part = file.metadata("goal_tokens") == "1";
      for (std::size_t i = 0; i < qk; ++i) {
        const bool bias_k = tensor.name.ends_with("in_proj_bias") && i >= std::size_t(D);
        if (zero_part || bias_k) {
          CHECK(std::abs(actual[i] - expected[i]) <= 1e-5f * scale);
        }
      }
      if (!zero_part) {
        const std::size_t n = tensor.name.ends_with("in_proj_bias") ? std::size_t(D) : qk;
        testing::check_close(actual.subspan(0, n), std::span<const float>(expected).subspan(0, n),
                             "gradient of " + tensor.name + " (q, k)");
      }
      testing::check_close(actual.subspan(qk), std::span<const float>(expected).subspan(qk),
                           "gradient of " + tensor.name + " (v)");
      continue;
    }
    testing::check_close(actual, expected, "gradient of " + tensor.name);
  }
  file.require_all_consumed();
}
}  // namespace

TEST_CASE("golden PyTorch: gated fusion, report form (float)") {
  constexpr auto single = GatedFusionPath::SingleKey, few = GatedFusionPath::FewKeys, general = GatedFusionPath::General;
  for (auto path : {single, general}) check_gated_fixture<GatedFusion<float, 8>>("gated_fusion_report_lg1.safetensors", path);
  for (auto path : {few, general})
    check_gated_fixture<GatedFusion<float, 8, 2>>("gated_fusion_report_h2_lg3.safetensors", path);
}
TEST_CASE("golden PyTorch: gated fusion, torch_bench.py's module (float)") {
  constexpr auto single = GatedFusionPath::SingleKey, few = GatedFusionPath::FewKeys, general = GatedFusionPath::General;
  using Plain1 = GatedFusion<float, 8, 1, GatedFusionForm::Plain>;
  using Plain2 = GatedFusion<float, 8, 2, GatedFusionForm::Plain>;
  for (auto path : {single, general}) check_gated_fixture<Plain1>("gated_fusion_plain_lg1.safetensors", path);
  for (auto path : {few, general}) check_gated_fixture<Plain2>("gated_fusion_plain_h2_lg4.safetensors", path);
}
