// VICReg variance and covariance terms (gcrl/nn/vicreg.hpp): known values, finite-difference
// gradients in double, the expander, and golden values from PyTorch (scripts/make_fusion_fixtures).
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <span>
#include <string>
#include <vector>

#include "../golden_check.hpp"
#include "../gradient_check.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/vicreg.hpp"

using namespace gcrl;
using namespace gcrl::nn;

namespace {

const std::string fixtures = GCRL_FIXTURE_DIR;

// N × D normal entries, column j scaled by scales[j] and shifted by j.
template <int D>
Rows<double, D> scaled_batch(int rows, const double (&scales)[D], Rng& rng) {
  Rows<double, D> z(rows, D);
  for (int r = 0; r < rows; ++r)
    for (int j = 0; j < D; ++j) z(r, j) = scales[j] * rng.normal() + j;
  return z;
}

template <int D>
std::span<double> span_of(Rows<double, D>& m) {
  return {m.data(), std::size_t(m.size())};
}
template <int D>
std::span<const double> cspan_of(const Rows<double, D>& m) {
  return {m.data(), std::size_t(m.size())};
}

}  // namespace

TEST_CASE("VICReg variance: known values") {
  VicRegWorkspace<double, 3> ws;
  // Columns of ±a with unbiased variance exactly 1: sqrt(1 + 1e-4) > 1, the hinge is inactive.
  const double a = std::sqrt(7.0 / 8.0);
  Rows<double, 3> unit(8, 3);
  for (int r = 0; r < 8; ++r) unit.row(r) << (r % 2 ? a : -a), (r < 4 ? a : -a), ((r / 2) % 2 ? a : -a);
  Rows<double, 3> dz = Rows<double, 3>::Zero(8, 3);
  CHECK(vicreg_variance(unit, ws, &dz) == 0.0);
  CHECK(dz.cwiseAbs().maxCoeff() == 0.0);
  // A constant batch: every column at relu(1 − sqrt(ε)) = 0.99, and no gradient (nothing to spread).
  Rows<double, 3> constant = Rows<double, 3>::Constant(5, 3, 2.5);
  dz.setZero(5, 3);
  CHECK(vicreg_variance(constant, ws, &dz) == doctest::Approx(0.99).epsilon(1e-14));
  CHECK(dz.cwiseAbs().maxCoeff() == 0.0);
  // One column shrunk to variance 1/4: only it counts, (1 − sqrt(0.25 + 1e-4)) / 3.
  Rows<double, 3> half = unit;
  half.col(1) *= 0.5;
  CHECK(vicreg_variance(half, ws) == doctest::Approx((1 - std::sqrt(0.25 + 1e-4)) / 3).epsilon(1e-14));
  // The hinge and ε are parameters: with γ = 2 the unit batch is penalised, (2 − sqrt(1 + ε)).
  CHECK(vicreg_variance(unit, ws, static_cast<Rows<double, 3>*>(nullptr), 1.0, 2.0) ==
        doctest::Approx(2 - std::sqrt(1 + 1e-4)).epsilon(1e-14));
}

TEST_CASE("VICReg covariance: known values") {
  VicRegWorkspace<double, 3> ws;
  // Centred, mutually orthogonal columns: a decorrelated batch has no covariance loss or gradient.
  Rows<double, 3> decorrelated(4, 3);
  decorrelated << 1, 1, 1,  //
      1, -1, -1,            //
      -1, 1, -1,            //
      -1, -1, 1;
  decorrelated.col(2) *= 3.0;    // scale does not matter
  decorrelated.col(0).array() += 5.0;  // nor does a shift
  Rows<double, 3> dz = Rows<double, 3>::Zero(4, 3);
  CHECK(vicreg_covariance(decorrelated, ws, &dz) == doctest::Approx(0.0).scale(1.0));
  CHECK(dz.cwiseAbs().maxCoeff() < 1e-15);
  // Two identical columns of variance v: C_01 = C_10 = v, so the term is 2v² / D.
  Rows<double, 2> twins(4, 2);
  twins << 1, 1, 2, 2, 3, 3, 6, 6;
  VicRegWorkspace<double, 2> ws2;
  const double mean = 3.0, v = ((1 - mean) * (1 - mean) + 1 + 0 + 9) / 3.0;
  CHECK(vicreg_covariance(twins, ws2) == doctest::Approx(2 * v * v / 2).epsilon(1e-14));
}

TEST_CASE("VICReg terms: gradients match finite differences") {
  Rng rng(11);
  // Columns below and above the hinge (std 0.3 … 2), so both branches of the relu are met.
  const double scales[6] = {0.3, 0.6, 0.9, 1.3, 1.6, 2.0};
  auto z = scaled_batch<6>(10, scales, rng);
  VicRegWorkspace<double, 6> ws;
  Rows<double, 6> dz = Rows<double, 6>::Zero(10, 6);
  SUBCASE("variance") {
    const double loss = vicreg_variance(z, ws, &dz, 1.0);
    CHECK(loss > 0.0);
    CHECK(dz.col(5).cwiseAbs().maxCoeff() == 0.0);  // std ≈ 2: inactive
    CHECK(testing::max_gradient_error(span_of(z), cspan_of(dz), [&] { return vicreg_variance(z, ws); }) < 1e-6);
  }
  SUBCASE("covariance") {
    const double loss = vicreg_covariance(z, ws, &dz, 1.0);
    CHECK(loss > 0.0);
    CHECK(testing::max_gradient_error(span_of(z), cspan_of(dz), [&] { return vicreg_covariance(z, ws); }) < 1e-6);
  }
  SUBCASE("combined, weighted 10 · variance + 1 · covariance; gradients accumulate") {
    const auto terms = vicreg_loss(z, ws, dz);
    CHECK(terms.total == doctest::Approx(10 * terms.variance + terms.covariance).epsilon(1e-14));
    CHECK(terms.variance == doctest::Approx(vicreg_variance(z, ws)).epsilon(1e-14));
    CHECK(terms.covariance == doctest::Approx(vicreg_covariance(z, ws)).epsilon(1e-14));
    auto f = [&] { return 10 * vicreg_variance(z, ws) + vicreg_covariance(z, ws); };
    CHECK(testing::max_gradient_error(span_of(z), cspan_of(dz), f) < 1e-6);
    // The accumulating calls give the same gradient as the combined one.
    Rows<double, 6> summed = Rows<double, 6>::Zero(10, 6);
    vicreg_variance(z, ws, &summed, 10.0);
    vicreg_covariance(z, ws, &summed, 1.0);
    CHECK((summed - dz).cwiseAbs().maxCoeff() < 1e-15);
  }
}

TEST_CASE("VICReg expander: the report's d → 128 → 128 → 64, names, gradients through both terms") {
  using Expander = VicRegExpander<double, 8>;
  ParameterArena<double> arena(Expander::arena_size);
  Expander expander(arena, "expander");
  Rng rng(12);
  expander.init_default(rng);
  // 25,920 parameters for d_model 8 (reference/gcsl_and_report_code.md §2.2), state_dict names.
  CHECK(arena.parameter_count() == 25920);
  REQUIRE(arena.tensors().size() == 6);
  CHECK(arena.tensors()[0].name == "expander.0.weight");
  CHECK(arena.tensors()[2].name == "expander.2.weight");
  CHECK(arena.tensors()[4].name == "expander.4.weight");
  CHECK(arena.tensors()[4].shape == std::vector<std::int64_t>{64, 128});

  Rows<double, 8> h(16, 8);
  for (int i = 0; i < h.size(); ++i) h.data()[i] = rng.normal();
  Expander::Workspace ews;
  Rows<double, 8> dh;
  SUBCASE("every entry, under a random projection of the output") {
    Rows<double, 64> r(16, 64);
    for (int i = 0; i < r.size(); ++i) r.data()[i] = rng.normal();
    expander.forward(h, ews);
    arena.zero_grad();
    expander.backward(h, r, ews, &dh);
    auto loss = [&] {
      Expander::Workspace scratch;
      return (expander.forward(h, scratch).array() * r.array()).sum();
    };
    // Piecewise linear in any single weight or input (a ReLU MLP under a linear loss): central
    // differences are exact away from the kinks, so a step of 1e-4 keeps rounding negligible.
    const double step = 1e-4;
    for (const auto& tensor : arena.tensors()) {
      INFO("tensor ", tensor.name);
      const std::size_t stride = std::max<std::size_t>(1, tensor.size / 50);
      CHECK(testing::max_gradient_error(arena.value_of(tensor), arena.grad_of(tensor), loss, stride, step) < 1e-6);
    }
    CHECK(testing::max_gradient_error(span_of(h), cspan_of(dh), loss, 1, step) < 1e-6);
  }
  SUBCASE("10 · variance + 1 · covariance of the expander output, along the gradient") {
    // Entry by entry the VICReg loss (≈ 9 here, mostly the hinge's constant part) is too large
    // next to the smallest of these gradients (≈ 1e-8) for double central differences, so the
    // chain is checked as one directional derivative: along the unit gradient u (parameters
    // and input together) dL/dt = |∇L|.
    VicRegWorkspace<double, 64> vws;
    arena.zero_grad();
    const auto& z = expander.forward(h, ews);
    const auto terms = vicreg_loss(z, vws, ews.output_gradient());
    CHECK(terms.variance > 0.0);
    CHECK(terms.covariance > 0.0);
    expander.backward(h, ews, &dh);
    auto loss = [&] {
      Expander::Workspace scratch;
      VicRegWorkspace<double, 64> vscratch;
      Rows<double, 64> unused;
      return vicreg_loss(expander.forward(h, scratch), vscratch, unused).total;
    };
    auto values = arena.values();
    const auto grads = arena.grads();
    double norm = dh.squaredNorm();
    for (double g : grads) norm += g * g;
    norm = std::sqrt(norm);
    const std::vector<double> values0(values.begin(), values.end());
    const Rows<double, 8> h0 = h;
    auto move_to = [&](double t) {
      for (std::size_t i = 0; i < values.size(); ++i) values[i] = values0[i] + t * grads[i] / norm;
      h = h0 + (t / norm) * dh;
    };
    const double step = 1e-5;
    move_to(step);
    const double plus = loss();
    move_to(-step);
    const double minus = loss();
    move_to(0);
    CHECK(testing::relative_error(norm, (plus - minus) / (2 * step)) < 1e-6);
  }
}

TEST_CASE("VICReg: the workspace is reused for batches of the same size") {
  Rng rng(13);
  const double scales[4] = {0.5, 1.0, 1.5, 2.0};
  auto z = scaled_batch<4>(32, scales, rng);
  VicRegWorkspace<double, 4> ws;
  Rows<double, 4> dz;
  vicreg_loss(z, ws, dz);
  const double* centred = ws.centred.data();
  const double* covariance = ws.covariance.data();
  const double* gradient = dz.data();
  z *= 1.5;
  vicreg_loss(z, ws, dz);
  CHECK(ws.centred.data() == centred);
  CHECK(ws.covariance.data() == covariance);
  CHECK(dz.data() == gradient);
}

TEST_CASE("golden PyTorch: VICReg variance and covariance terms and their input gradients (float)") {
  auto file = SafetensorsFile::load(fixtures + "/vicreg.safetensors");
  const auto z = testing::read_rows<float, 6>(file, "input.z");
  const auto n = static_cast<int>(z.rows());
  VicRegWorkspace<float, 6> ws;
  Rows<float, 6> dz = Rows<float, 6>::Zero(n, 6);
  const float variance = vicreg_variance(z, ws, &dz);
  CHECK(variance == doctest::Approx(file.read_vector<float>("output.variance")[0]).epsilon(1e-5));
  testing::check_close(dz, file.read_vector<float>("grad.variance"), "variance gradient");
  dz.setZero();
  const float covariance = vicreg_covariance(z, ws, &dz);
  CHECK(covariance == doctest::Approx(file.read_vector<float>("output.covariance")[0]).epsilon(1e-5));
  testing::check_close(dz, file.read_vector<float>("grad.covariance"), "covariance gradient");
  const auto terms = vicreg_loss(z, ws, dz);  // μ = 10, ν = 1, as the fixture
  CHECK(terms.total == doctest::Approx(file.read_vector<float>("output.total")[0]).epsilon(1e-5));
  testing::check_close(dz, file.read_vector<float>("grad.total"), "total gradient");
  file.require_all_consumed();
}
