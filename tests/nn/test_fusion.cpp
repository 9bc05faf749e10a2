// Goal fusion (gcrl/nn/{goal_fusion,film,concat_fusion}.hpp): forward against the equations,
// finite-difference gradients in double, workspace reuse, and golden values from PyTorch
// (scripts/make_fusion_fixtures).
#include <doctest/doctest.h>

#include <algorithm>
#include <span>
#include <vector>
#include <string>

#include "../golden_check.hpp"
#include "../gradient_check.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/concat_fusion.hpp"
#include "gcrl/nn/film.hpp"
#include "gcrl/nn/goal_fusion.hpp"
#include "gcrl/nn/linear.hpp"

using namespace gcrl;
using namespace gcrl::nn;

static_assert(GoalFusion<Film<float, 8>>);
static_assert(GoalFusion<Film<double, 4, 5, 8>>);
static_assert(GoalFusion<ConcatFusion<float, 8>>);
static_assert(GoalFusion<ConcatFusion<double, 4, 5>>);
static_assert(GoalFusion<NoFusion<float, 8>>);
static_assert(!GoalFusion<Linear<float, 8, 8>>);

namespace {

const std::string fixtures = GCRL_FIXTURE_DIR;

template <class S, int D>
Rows<S, D> random_rows(int rows, Rng& rng) {
  Rows<S, D> x(rows, D);
  for (int i = 0; i < x.size(); ++i) x.data()[i] = S(rng.normal());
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

// Gradients of L = Σ out ⊙ R w.r.t. every parameter, the tokens and the goal, for any fusion.
template <class Fusion>
void check_fusion_gradients(Fusion& fusion, ParameterArena<double>& arena, int batch, int steps, Rng& rng) {
  constexpr int D = Fusion::d_model, G = Fusion::goal_dim;
  auto tokens = random_rows<double, D>(batch * steps, rng);
  auto goal = random_rows<double, G>(batch, rng);
  auto upstream = random_rows<double, D>(batch * steps, rng);
  typename Fusion::Workspace ws;
  Rows<double, D> out, dtokens;
  Rows<double, G> dgoal;
  fusion.forward(tokens, goal, batch, steps, out, ws);
  arena.zero_grad();
  fusion.backward(tokens, goal, upstream, ws, &dtokens, &dgoal);
  auto loss = [&] {
    typename Fusion::Workspace scratch;
    Rows<double, D> y;
    fusion.forward(tokens, goal, batch, steps, y, scratch);
    return (y.array() * upstream.array()).sum();
  };
  // The loss is piecewise linear in any single parameter, token entry or goal entry (a ReLU MLP,
  // then an affine map of γ, β; or one Linear), so central differences are exact away from the
  // kinks, and a step of 1e-4 keeps the rounding of L (≈ 1e-16·|L| / step) well below the
  // smallest gradient entries of the MLP's first layer (≈ 1e-6).
  const double step = 1e-4;
  for (const auto& tensor : arena.tensors()) {
    INFO("tensor ", tensor.name);
    const std::size_t stride = std::max<std::size_t>(1, tensor.size / 200);
    CHECK(testing::max_gradient_error(arena.value_of(tensor), arena.grad_of(tensor), loss, stride, step) < 1e-6);
  }
  CHECK(testing::max_gradient_error(span_of(tokens), cspan_of(dtokens), loss, 1, step) < 1e-6);
  CHECK(testing::max_gradient_error(span_of(goal), cspan_of(dgoal), loss, 1, step) < 1e-6);
  // Backward without the input gradients accumulates the same parameter gradients again.
  std::vector<double> first(arena.grads().begin(), arena.grads().end());
  fusion.backward(tokens, goal, upstream, ws, nullptr, nullptr);
  for (std::size_t i = 0; i < first.size(); ++i) REQUIRE(arena.grads()[i] == doctest::Approx(2 * first[i]));
}

// A second forward/backward of the same shape reuses every buffer; another shape still works.
template <class Fusion>
void check_workspace_reuse(const Fusion& const_fusion, Fusion& fusion, Rng& rng) {
  constexpr int D = Fusion::d_model, G = Fusion::goal_dim;
  using S = typename Fusion::Scalar;
  auto tokens = random_rows<S, D>(4 * 6, rng);
  auto goal = random_rows<S, G>(4, rng);
  typename Fusion::Workspace ws;
  Rows<S, D> out, dtokens;
  Rows<S, G> dgoal;
  const_fusion.forward(tokens, goal, 4, 6, out, ws);
  fusion.backward(tokens, goal, out, ws, &dtokens, &dgoal);
  const S* pointers[3] = {out.data(), dtokens.data(), dgoal.data()};
  const_fusion.forward(tokens, goal, 4, 6, out, ws);
  fusion.backward(tokens, goal, out, ws, &dtokens, &dgoal);
  CHECK(out.data() == pointers[0]);
  CHECK(dtokens.data() == pointers[1]);
  CHECK(dgoal.data() == pointers[2]);
  // Runtime batch and steps: 2 sequences of 9 tokens through the same layer and workspace.
  auto tokens2 = random_rows<S, D>(2 * 9, rng);
  auto goal2 = random_rows<S, G>(2, rng);
  const_fusion.forward(tokens2, goal2, 2, 9, out, ws);
  fusion.backward(tokens2, goal2, out, ws, &dtokens, &dgoal);
  CHECK(out.rows() == 18);
  CHECK(dtokens.rows() == 18);
  CHECK(dgoal.rows() == 2);
}

}  // namespace

TEST_CASE("FiLM: F' = γ⊙F + β + F with (γ, β) = MLP(g), the goal broadcast over each sequence") {
  using Layer = Film<double, 4, 5, 8>;
  ParameterArena<double> arena(Layer::arena_size);
  Layer film(arena, "goal_film");
  Rng rng(21);
  film.init_default(rng);
  CHECK(arena.tensors().size() == 6);
  CHECK(arena.tensors()[0].name == "goal_film.net.0.weight");
  CHECK(arena.tensors()[4].name == "goal_film.net.4.weight");
  CHECK(arena.tensors()[4].shape == std::vector<std::int64_t>{8, 8});  // 2·D outputs

  const int batch = 3, steps = 4;
  auto tokens = random_rows<double, 4>(batch * steps, rng);
  auto goal = random_rows<double, 5>(batch, rng);
  Layer::Workspace ws;
  Rows<double, 4> out;
  film.forward(tokens, goal, batch, steps, out, ws);
  typename Layer::Generator::Workspace generator_ws;
  const auto& gamma_beta = film.generator.forward(goal, generator_ws);
  for (int b = 0; b < batch; ++b)
    for (int t = 0; t < steps; ++t)
      for (int j = 0; j < 4; ++j) {
        const double f = tokens(b * steps + t, j);
        CHECK(out(b * steps + t, j) == doctest::Approx(gamma_beta(b, j) * f + gamma_beta(b, 4 + j) + f));
      }
  // A zero MLP output is the identity (the residual).
  film.generator.layer<2>().weight.setZero();
  film.generator.layer<2>().bias.setZero();
  film.forward(tokens, goal, batch, steps, out, ws);
  CHECK((out - tokens).cwiseAbs().maxCoeff() == 0.0);
}

TEST_CASE("FiLM: gradients match finite differences (parameters, tokens, goal)") {
  Rng rng(22);
  SUBCASE("goal of its own width, small MLP") {
    using Layer = Film<double, 4, 5, 8>;
    ParameterArena<double> arena(Layer::arena_size);
    Layer film(arena, "film");
    film.init_default(rng);
    check_fusion_gradients(film, arena, 3, 4, rng);
  }
  SUBCASE("the report's shape: goal token of width d_model, 128-wide MLP") {
    using Layer = Film<double, 8>;
    ParameterArena<double> arena(Layer::arena_size);
    Layer film(arena, "film");
    film.init_default(rng);
    check_fusion_gradients(film, arena, 2, 5, rng);
  }
  SUBCASE("one token per sequence") {
    using Layer = Film<double, 3, 2, 6>;
    ParameterArena<double> arena(Layer::arena_size);
    Layer film(arena, "film");
    film.init_default(rng);
    check_fusion_gradients(film, arena, 4, 1, rng);
  }
}

TEST_CASE("ConcatFusion: Linear(D + G → D) of [token ; goal], the goal broadcast over each sequence") {
  using Layer = ConcatFusion<double, 4, 3>;
  ParameterArena<double> arena(Layer::arena_size);
  Layer concat(arena, "concat");
  Rng rng(23);
  concat.init_default(rng);
  CHECK(arena.tensors()[0].name == "concat.proj.weight");
  CHECK(arena.tensors()[0].shape == std::vector<std::int64_t>{4, 7});
  CHECK(arena.tensors()[1].name == "concat.proj.bias");
  const int batch = 2, steps = 3;
  auto tokens = random_rows<double, 4>(batch * steps, rng);
  auto goal = random_rows<double, 3>(batch, rng);
  Layer::Workspace ws;
  Rows<double, 4> out;
  concat.forward(tokens, goal, batch, steps, out, ws);
  Rows<double, 7> joined(batch * steps, 7);
  for (int r = 0; r < batch * steps; ++r) joined.row(r) << tokens.row(r), goal.row(r / steps);
  Rows<double, 4> expected;
  concat.projection.forward(joined, expected);
  CHECK((out - expected).cwiseAbs().maxCoeff() < 1e-14);
}

TEST_CASE("ConcatFusion: gradients match finite differences (parameters, tokens, goal)") {
  Rng rng(24);
  SUBCASE("goal of its own width") {
    using Layer = ConcatFusion<double, 4, 3>;
    ParameterArena<double> arena(Layer::arena_size);
    Layer concat(arena, "concat");
    concat.init_default(rng);
    check_fusion_gradients(concat, arena, 3, 4, rng);
  }
  SUBCASE("goal token of width d_model") {
    using Layer = ConcatFusion<double, 8>;
    ParameterArena<double> arena(Layer::arena_size);
    Layer concat(arena, "concat");
    concat.init_default(rng);
    check_fusion_gradients(concat, arena, 2, 5, rng);
  }
  SUBCASE("a one-dimensional goal") {
    using Layer = ConcatFusion<double, 5, 1>;
    ParameterArena<double> arena(Layer::arena_size);
    Layer concat(arena, "concat");
    concat.init_default(rng);
    check_fusion_gradients(concat, arena, 3, 2, rng);
  }
}

TEST_CASE("ConcatFusion in float at the L size (d_model 32, 50 tokens) agrees with the explicit concatenation") {
  // The float products take gemm's AVX-512 paths with strided weight halves; check them against
  // one Linear on the concatenated rows.
  using Layer = ConcatFusion<float, 32>;
  ParameterArena<float> arena(Layer::arena_size);
  Layer concat(arena, "concat");
  Rng rng(25);
  concat.init_default(rng);
  const int batch = 16, steps = 50, rows = batch * steps;
  auto tokens = random_rows<float, 32>(rows, rng);
  auto goal = random_rows<float, 32>(batch, rng);
  auto upstream = random_rows<float, 32>(rows, rng);
  Layer::Workspace ws;
  Rows<float, 32> out, dtokens;
  Rows<float, 32> dgoal;
  concat.forward(tokens, goal, batch, steps, out, ws);
  arena.zero_grad();
  concat.backward(tokens, goal, upstream, ws, &dtokens, &dgoal);
  const std::vector<float> fused_grads(arena.grads().begin(), arena.grads().end());

  Rows<float, 64> joined(rows, 64), djoined;
  for (int r = 0; r < rows; ++r) joined.row(r) << tokens.row(r), goal.row(r / steps);
  Rows<float, 32> expected;
  concat.projection.forward(joined, expected);
  arena.zero_grad();
  concat.projection.backward(joined, upstream, &djoined);
  testing::check_close(out, {expected.data(), std::size_t(expected.size())}, "output", 1e-4f);
  Rows<float, 32> expected_dtokens = djoined.leftCols<32>();
  Rows<float, 32> expected_dgoal = Rows<float, 32>::Zero(batch, 32);
  for (int r = 0; r < rows; ++r) expected_dgoal.row(r / steps) += djoined.row(r).rightCols<32>();
  testing::check_close(dtokens, {expected_dtokens.data(), std::size_t(expected_dtokens.size())}, "d tokens", 1e-4f);
  testing::check_close(dgoal, {expected_dgoal.data(), std::size_t(expected_dgoal.size())}, "d goal", 1e-4f);
  testing::check_close(fused_grads, arena.grads(), "parameter gradients", 1e-4f);
}

TEST_CASE("NoFusion ('Base'): tokens pass through, the goal gets no gradient") {
  ParameterArena<double> arena(0);
  NoFusion<double, 4, 2> none(arena, "none");
  Rng rng(26);
  auto tokens = random_rows<double, 4>(6, rng);
  auto goal = random_rows<double, 2>(2, rng);
  NoFusion<double, 4, 2>::Workspace ws;
  Rows<double, 4> out, dtokens;
  Rows<double, 2> dgoal;
  none.forward(tokens, goal, 2, 3, out, ws);
  CHECK(out == tokens);
  none.backward(tokens, goal, tokens, ws, &dtokens, &dgoal);
  CHECK(dtokens == tokens);
  CHECK(dgoal.rows() == 2);
  CHECK(dgoal.cwiseAbs().maxCoeff() == 0.0);
}

TEST_CASE("goal fusion: workspaces are reused for the same batch shape") {
  Rng rng(27);
  {
    using Layer = Film<float, 8>;
    ParameterArena<float> arena(Layer::arena_size);
    Layer film(arena, "film");
    film.init_default(rng);
    check_workspace_reuse<Layer>(film, film, rng);
  }
  {
    using Layer = ConcatFusion<float, 8>;
    ParameterArena<float> arena(Layer::arena_size);
    Layer concat(arena, "concat");
    concat.init_default(rng);
    check_workspace_reuse<Layer>(concat, concat, rng);
  }
}

namespace {
// Loads a fusion fixture's weights and inputs, runs forward and backward in float and
// compares the output and every gradient with PyTorch's.
template <class Fusion>
void check_fusion_fixture(const std::string& file_name, const std::string& name) {
  constexpr int D = Fusion::d_model, G = Fusion::goal_dim;
  auto file = SafetensorsFile::load(fixtures + "/" + file_name);
  const int batch = std::stoi(file.metadata("batch")), steps = std::stoi(file.metadata("steps"));
  REQUIRE(std::stoi(file.metadata("d_model")) == D);
  REQUIRE(std::stoi(file.metadata("goal_dim")) == G);
  ParameterArena<float> arena(Fusion::arena_size);
  Fusion fusion(arena, name);
  commit_parameters(arena, stage_parameters(file, arena));
  const auto tokens = testing::read_rows<float, D>(file, "input.tokens");
  const auto goal = testing::read_rows<float, G>(file, "input.goal");
  const auto upstream = testing::read_rows<float, D>(file, "input.output_grad");
  typename Fusion::Workspace ws;
  Rows<float, D> out, dtokens;
  Rows<float, G> dgoal;
  fusion.forward(tokens, goal, batch, steps, out, ws);
  testing::check_close(out, file.read_vector<float>("output.tokens"), "output");
  arena.zero_grad();
  fusion.backward(tokens, goal, upstream, ws, &dtokens, &dgoal);
  testing::check_close(dtokens, file.read_vector<float>("grad.tokens"), "d tokens");
  testing::check_close(dgoal, file.read_vector<float>("grad.goal"), "d goal");
  for (const auto& tensor : arena.tensors())
    testing::check_close(arena.grad_of(tensor), file.read_vector<float>("grad." + tensor.name),
                         "gradient of " + tensor.name);
  file.require_all_consumed();
}
}  // namespace

TEST_CASE("golden PyTorch: residual FiLM, output and gradients (float)") {
  check_fusion_fixture<Film<float, 8, 8, 16>>("film.safetensors", "film");
}

TEST_CASE("golden PyTorch: concat fusion, output and gradients (float)") {
  check_fusion_fixture<ConcatFusion<float, 8, 8>>("concat_fusion.safetensors", "concat");
}
