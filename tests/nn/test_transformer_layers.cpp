// The transformer's small layers: LayerNorm, GELU, Dropout, Embedding and the positional
// encodings. Gradients against finite differences in double; LayerNorm and GELU against
// PyTorch (scripts/make_transformer_fixtures).
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "../gradient_check.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/dropout.hpp"
#include "gcrl/nn/embedding.hpp"
#include "gcrl/nn/hash_dropout.hpp"
#include "gcrl/nn/layer_norm.hpp"
#include "gcrl/nn/positional_encoding.hpp"

using namespace gcrl;
using namespace gcrl::nn;

namespace {

template <class S, int D>
Rows<S, D> random_rows(int rows, Rng& rng, double stddev = 1.0) {
  Rows<S, D> x(rows, D);
  for (int i = 0; i < x.size(); ++i) x.data()[i] = S(rng.normal(0.0, stddev));
  return x;
}

template <int D>
double project(const Rows<double, D>& y, const Rows<double, D>& r) {
  return (y.array() * r.array()).sum();
}

template <int D>
std::span<double> span_of(Rows<double, D>& x) {
  return {x.data(), std::size_t(x.size())};
}
template <int D>
std::span<const double> cspan_of(const Rows<double, D>& x) {
  return {x.data(), std::size_t(x.size())};
}

const std::string fixtures = GCRL_FIXTURE_DIR;

// |a − b| ≤ 1e-5·max(|b|, a tenth of the tensor's largest |b|).
void check_close(std::span<const float> actual, std::span<const float> expected, const std::string& what) {
  REQUIRE(actual.size() == expected.size());
  float scale = 0;
  for (float e : expected) scale = std::max(scale, std::abs(e));
  float worst = 0;
  for (std::size_t i = 0; i < actual.size(); ++i)
    worst = std::max(worst, std::abs(actual[i] - expected[i]) / std::max(std::abs(expected[i]), 0.1f * scale));
  INFO(what, ": worst relative error ", worst);
  CHECK(worst <= 1e-5f);
}

}  // namespace

TEST_CASE("LayerNorm: normalises each row, names like torch, gradients match finite differences") {
  Rng rng(11);
  using Norm = LayerNorm<double, 6>;
  ParameterArena<double> arena(Norm::arena_size);
  Norm norm(arena, "norm");
  norm.init_default();
  CHECK(arena.tensors()[0].name == "norm.weight");
  CHECK(arena.tensors()[1].name == "norm.bias");
  auto x = random_rows<double, 6>(7, rng, 3.0);
  Rows<double, 6> y;
  Norm::Workspace ws;
  norm.forward(x, y, ws);
  for (int r = 0; r < 7; ++r) {
    CHECK(std::abs(y.row(r).mean()) < 1e-12);
    CHECK(y.row(r).squaredNorm() / 6 == doctest::Approx(1.0 / (1.0 + 1e-5 / ((x.row(r).array() - x.row(r).mean()).square().mean()))).epsilon(1e-9));
  }
  for (int i = 0; i < 6; ++i) {
    norm.weight[i] = rng.normal();
    norm.bias[i] = rng.normal();
  }
  auto r = random_rows<double, 6>(7, rng);
  norm.forward(x, y, ws);
  arena.zero_grad();
  Rows<double, 6> dx;
  norm.backward(x, r, ws, &dx);
  auto loss = [&] {
    Rows<double, 6> out;
    Norm::Workspace scratch;
    norm.forward(x, out, scratch);
    return project(out, r);
  };
  testing::check_arena_gradients(arena, loss);
  CHECK(testing::max_gradient_error(span_of(x), cspan_of(dx), loss) < 1e-6);
  // dx may alias dy.
  Rows<double, 6> in_place = r;
  arena.zero_grad();
  norm.backward(x, in_place, ws, &in_place);
  CHECK((in_place - dx).cwiseAbs().maxCoeff() < 1e-15);
}

TEST_CASE("GELU: the exact erf form, and backward matches finite differences") {
  Rng rng(12);
  auto x = random_rows<double, 5>(6, rng, 2.0);
  auto r = random_rows<double, 5>(6, rng);
  Rows<double, 5> y, dx;
  GELU::forward(x, y);
  for (int i = 0; i < x.size(); ++i) {
    const double v = x.data()[i];
    CHECK(y.data()[i] == doctest::Approx(0.5 * v * (1 + std::erf(v / std::sqrt(2.0)))).epsilon(1e-14));
  }
  GELU::backward(x, r, dx);
  auto loss = [&] {
    Rows<double, 5> out;
    GELU::forward(x, out);
    return project(out, r);
  };
  CHECK(testing::max_gradient_error(span_of(x), cspan_of(dx), loss) < 1e-6);
  static_assert(Activation<GELU> && GELU::backward_reads_input);
  // Float agrees with double (Eigen's vectorised erf).
  const Rows<float, 5> xf = x.cast<float>();
  Rows<float, 5> yf, dxf;
  GELU::forward(xf, yf);
  GELU::backward(xf, Rows<float, 5>(r.cast<float>()), dxf);
  CHECK((yf.cast<double>() - y).cwiseAbs().maxCoeff() < 1e-6);
  CHECK((dxf.cast<double>() - dx).cwiseAbs().maxCoeff() < 1e-5);
}

TEST_CASE("Dropout: inverted scaling, identity in evaluation, seeded, gradient through a fixed mask") {
  Dropout<double, 8> dropout(0.25, Rng(3));
  Rng rng(13);
  auto x = random_rows<double, 8>(500, rng);
  Rows<double, 8> y;
  Dropout<double, 8>::Workspace ws;
  dropout.forward(x, y, ws);
  int dropped = 0;
  for (int i = 0; i < x.size(); ++i) {
    if (y.data()[i] == 0.0) {
      ++dropped;
    } else {
      CHECK(y.data()[i] == doctest::Approx(x.data()[i] / 0.75).epsilon(1e-15));
    }
  }
  CHECK(std::abs(dropped / 4000.0 - 0.25) < 0.03);  // 4000 draws: σ ≈ 0.007
  // The same seed gives the same mask; the stream moves on.
  Dropout<double, 8> twin(0.25, Rng(3));
  Rows<double, 8> y2;
  Dropout<double, 8>::Workspace ws2;
  twin.forward(x, y2, ws2);
  CHECK(y2 == y);
  twin.forward(x, y2, ws2);
  CHECK(y2 != y);
  // Gradient through the mask of the first forward.
  auto small = random_rows<double, 8>(4, rng);
  auto r = random_rows<double, 8>(4, rng);
  dropout.forward(small, y, ws);
  Rows<double, 8> dx;
  Dropout<double, 8>::backward(r, ws, dx);
  auto loss = [&] {
    Rows<double, 8> out;
    Dropout<double, 8>::apply(small, ws, out);
    return project(out, r);
  };
  CHECK(testing::max_gradient_error(span_of(small), cspan_of(dx), loss) < 1e-6);
  // Evaluation mode: the identity, in place too, and so is the backward.
  dropout.set_training(false);
  dropout.forward(x, y, ws);
  CHECK(y == x);
  Dropout<double, 8>::backward(r, ws, dx);
  CHECK(dx == r);
  // p = 1 drops everything; p = 0 is the identity in training.
  Dropout<double, 8> all(1.0, Rng(1)), none(0.0, Rng(1));
  all.forward(x, y, ws);
  CHECK(y.cwiseAbs().maxCoeff() == 0.0);
  none.forward(x, y, ws);
  CHECK(y == x);
}

TEST_CASE("HashDropout: every element is kept by its hash and scaled, for any length, set or added") {
  HashDropout dropout(0.3, Rng(9));
  const auto mask = dropout.draw();
  REQUIRE(mask.active);
  const std::uint32_t threshold = std::uint32_t(0.3 * 4294967296.0 + 0.5);
  const float scale = float(1.0 / 0.7);
  for (std::size_t n = 1; n <= 70; ++n) {
    std::vector<float> x(n), set(n + 1, -7.0f), added(n + 1);
    for (std::size_t i = 0; i < n; ++i) x[i] = float(i) * 0.25f + 1.0f;
    for (std::size_t i = 0; i <= n; ++i) added[i] = float(i);
    dropout.apply<false>(mask, x.data(), set.data(), n);
    dropout.apply<true>(mask, x.data(), added.data(), n);
    bool exact = true;
    for (std::size_t i = 0; i < n; ++i) {
      const bool keep = HashDropout::hash(mask.seed, std::uint32_t(i)) >= threshold;
      const float expected = keep ? x[i] * scale : 0.0f;
      exact &= set[i] == expected && added[i] == float(i) + expected;
    }
    INFO("n ", n);
    CHECK(exact);
    CHECK(set[n] == -7.0f);  // nothing written past the end
    CHECK(added[n] == float(n));
  }
  std::vector<float> ones(1 << 16, 1.0f);
  dropout.apply<false>(mask, ones.data(), ones.data(), ones.size());
  const double kept = double(std::count(ones.begin(), ones.end(), scale)) / double(ones.size());
  CHECK(kept == doctest::Approx(0.7).epsilon(0.01));
}

TEST_CASE("Embedding: lookup, scatter-add gradient, torch's name and a clear error out of range") {
  using Table = Embedding<double, 10, 4>;
  ParameterArena<double> arena(Table::arena_size);
  Table table(arena, "timestep");
  Rng rng(14);
  table.init_default(rng);
  CHECK(arena.tensors()[0].name == "timestep.weight");
  CHECK(arena.tensors()[0].shape == std::vector<std::int64_t>{10, 4});
  const std::vector<int> indices{3, 0, 3, 9, 7};
  Rows<double, 4> y;
  table.forward(indices, y);
  for (int r = 0; r < 5; ++r) CHECK(y.row(r) == table.weight.row(indices[std::size_t(r)]));
  auto dy = random_rows<double, 4>(5, rng);
  arena.zero_grad();
  table.backward(indices, dy);
  CHECK((table.weight_grad.row(3) - dy.row(0) - dy.row(2)).cwiseAbs().maxCoeff() < 1e-15);
  auto loss = [&] {
    Rows<double, 4> out;
    table.forward(indices, out);
    return project(out, dy);
  };
  testing::check_arena_gradients(arena, loss);
  const std::vector<int> bad{2, 10};
  CHECK_THROWS_WITH_AS(table.forward(bad, y), doctest::Contains("timestep.weight"), Error);
}

TEST_CASE("positional encodings: none, sinusoidal (Vaswani et al.), learned; a compile-time choice") {
  ParameterArena<double> arena(PositionalEncoding<Positional::Learned, double, 12, 6>::arena_size);
  PositionalEncoding<Positional::None, double, 12, 6> none(arena, "none");
  PositionalEncoding<Positional::Sinusoidal, double, 12, 6> sinusoidal(arena, "sin");
  PositionalEncoding<Positional::Learned, double, 12, 6> learned(arena, "pos_emb");
  static_assert(decltype(none)::arena_size == 0 && decltype(sinusoidal)::arena_size == 0);
  CHECK(arena.tensors().size() == 1);
  CHECK(arena.tensors()[0].name == "pos_emb.weight");
  Rng rng(15);
  learned.init_default(rng);
  const int batch = 3, length = 5;
  auto x = random_rows<double, 6>(batch * length, rng);
  Rows<double, 6> y = x;
  none.forward(y, batch);
  CHECK(y == x);
  sinusoidal.forward(y, batch);
  for (int b = 0; b < batch; ++b)
    for (int t = 0; t < length; ++t)
      for (int i = 0; i < 6; ++i) {
        const double angle = t / std::pow(10000.0, double(i / 2 * 2) / 6);
        const double expected = x(b * length + t, i) + (i % 2 == 0 ? std::sin(angle) : std::cos(angle));
        CHECK(y(b * length + t, i) == doctest::Approx(expected).epsilon(1e-12));
      }
  y = x;
  learned.forward(y, batch);
  CHECK((y.middleRows(length, length) - x.middleRows(length, length) - learned.table.weight.topRows(length))
            .cwiseAbs()
            .maxCoeff() < 1e-15);
  auto r = random_rows<double, 6>(batch * length, rng);
  arena.zero_grad();
  learned.backward(r, batch);
  auto loss = [&] {
    Rows<double, 6> out = x;
    learned.forward(out, batch);
    return project(out, r);
  };
  testing::check_arena_gradients(arena, loss);
  Rows<double, 6> too_long = random_rows<double, 6>(13, rng);
  CHECK_THROWS_AS(sinusoidal.forward(too_long, 1), Error);
}

TEST_CASE("LayerNorm: float agrees with double on rows of 8, odd row counts and dx aliasing dy included") {
  Rng rng(31);
  for (int rows : {1, 2, 7, 64, 101}) {
    ParameterArena<double> arena_d(LayerNorm<double, 8>::arena_size);
    ParameterArena<float> arena_f(LayerNorm<float, 8>::arena_size);
    LayerNorm<double, 8> norm_d(arena_d, "norm");
    LayerNorm<float, 8> norm_f(arena_f, "norm");
    for (int j = 0; j < 8; ++j) {
      norm_d.weight[j] = 1.0 + 0.3 * rng.normal();
      norm_d.bias[j] = 0.2 * rng.normal();
      norm_f.weight[j] = float(norm_d.weight[j]);
      norm_f.bias[j] = float(norm_d.bias[j]);
    }
    Rows<double, 8> x = random_rows<double, 8>(rows, rng) * 3.0, dy = random_rows<double, 8>(rows, rng);
    x.col(2).array() += 5.0;  // a mean far from zero
    Rows<float, 8> xf = x.cast<float>(), dyf = dy.cast<float>(), yf, dxf;
    Rows<double, 8> y, dx;
    LayerNorm<double, 8>::Workspace ws_d;
    LayerNorm<float, 8>::Workspace ws_f;
    norm_d.forward(x, y, ws_d);
    norm_f.forward(xf, yf, ws_f);
    arena_d.zero_grad();
    arena_f.zero_grad();
    norm_d.backward(x, dy, ws_d, &dx);
    norm_f.backward(xf, dyf, ws_f, &dxf);
    CHECK((yf.cast<double>() - y).cwiseAbs().maxCoeff() < 1e-5);
    CHECK((dxf.cast<double>() - dx).cwiseAbs().maxCoeff() < 1e-5);
    for (int j = 0; j < 8; ++j) {
      CHECK(std::abs(norm_f.weight_grad[j] - norm_d.weight_grad[j]) < 1e-5 * rows);
      CHECK(std::abs(norm_f.bias_grad[j] - norm_d.bias_grad[j]) < 1e-5 * rows);
    }
    // dx may alias dy
    Rows<float, 8> in_place = dyf;
    norm_f.backward(xf, in_place, ws_f, &in_place);
    CHECK((in_place - dxf).cwiseAbs().maxCoeff() == 0.0f);
  }
}

TEST_CASE("golden PyTorch: nn.LayerNorm and nn.GELU values and gradients") {
  auto file = SafetensorsFile::load(fixtures + "/layer_norm_gelu.safetensors");
  {
    using Norm = LayerNorm<float, 8>;
    ParameterArena<float> arena(Norm::arena_size);
    Norm norm(arena, "norm");
    commit_parameters(arena, stage_parameters(file, arena));
    const auto input = file.read_vector<float>("norm.input");
    const int rows = int(input.size() / 8);
    Rows<float, 8> x = Eigen::Map<const Rows<float, 8>>(input.data(), rows, 8);
    const auto upstream = file.read_vector<float>("norm.upstream");
    Rows<float, 8> r = Eigen::Map<const Rows<float, 8>>(upstream.data(), rows, 8);
    Rows<float, 8> y, dx;
    Norm::Workspace ws;
    norm.forward(x, y, ws);
    check_close({y.data(), std::size_t(y.size())}, file.read_vector<float>("norm.output"), "LayerNorm output");
    arena.zero_grad();
    norm.backward(x, r, ws, &dx);
    check_close({dx.data(), std::size_t(dx.size())}, file.read_vector<float>("norm.grad.input"), "LayerNorm dx");
    for (const auto& tensor : arena.tensors())
      check_close(arena.grad_of(tensor), file.read_vector<float>("grad." + tensor.name), "gradient of " + tensor.name);
  }
  {
    const auto input = file.read_vector<float>("gelu.input");
    const int rows = int(input.size() / 16);
    Rows<float, 16> x = Eigen::Map<const Rows<float, 16>>(input.data(), rows, 16);
    const auto upstream = file.read_vector<float>("gelu.upstream");
    Rows<float, 16> r = Eigen::Map<const Rows<float, 16>>(upstream.data(), rows, 16);
    Rows<float, 16> y, dx;
    GELU::forward(x, y);
    GELU::backward(x, r, dx);
    check_close({y.data(), std::size_t(y.size())}, file.read_vector<float>("gelu.output"), "GELU output");
    check_close({dx.data(), std::size_t(dx.size())}, file.read_vector<float>("gelu.grad.input"), "GELU dx");
  }
  file.require_all_consumed();
}
