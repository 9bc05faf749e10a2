// Golden values of the whole transformer GCSL policy from PyTorch (scripts/make_policy_fixtures):
// the report's layout (all state slots, the goal token written at t_g, the hindsight key-padding mask on
// the encoder's source and the decoder's memory, nn.Transformer norm_first) in float64, against
// TransformerPolicy<double, ...>'s compact layout (goal token right after s_{t_s}, the rest hidden by
// length). The loss, the decoded tokens and every parameter gradient must agree to rounding.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <span>
#include <string>
#include <vector>

#include "../golden_check.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/transformer_policy.hpp"
#include "tiny_policy.hpp"

namespace {

using namespace gcrl;
using namespace gcrl::nn;

using testing::TinyConfig;
using testing::TinyEnv;

// Worst |a − e| relative to max(|e|, a tenth of the tensor's largest |e|) (entries that are zero in exact
// arithmetic, such as the gradient of an attention key bias, are judged at the tensor's scale).
struct Difference {
  double relative = 0;
  double absolute = 0;
};
Difference difference(std::span<const double> actual, std::span<const double> expected) {
  REQUIRE(actual.size() == expected.size());
  double scale = 0;
  for (double e : expected) scale = std::max(scale, std::abs(e));
  Difference d;
  for (std::size_t i = 0; i < actual.size(); ++i) {
    const double error = std::abs(actual[i] - expected[i]);
    const double reference = std::max({std::abs(expected[i]), 0.1 * scale, 1e-300});
    d.relative = std::max(d.relative, error / reference);
    d.absolute = std::max(d.absolute, error);
  }
  return d;
}

std::vector<int> read_ints(SafetensorsFile& file, const std::string& name) {
  const auto values = file.read_vector<std::int64_t>(name);
  return {values.begin(), values.end()};
}

template <class Config>
void check_policy_fixture(const std::string& file_name, int group_size) {
  using Policy = TransformerPolicy<double, TinyEnv, Config>;
  constexpr int obs_dim = TinyEnv::obs_dim, goal_dim = TinyEnv::goal_dim, d_model = Policy::d_model;
  constexpr double tolerance = 1e-9;
  INFO("fixture ", file_name, ", group size ", group_size);
  auto file = SafetensorsFile::load(std::string(GCRL_FIXTURE_DIR) + "/" + file_name);
  const int size = std::stoi(file.metadata("batch")), horizon = std::stoi(file.metadata("horizon"));
  REQUIRE(file.metadata("vicreg") == (Policy::vicreg ? "1" : "0"));

  Rng rng(1);
  Policy policy(rng);
  policy.set_group_size(group_size);
  commit_parameters(policy.parameters(), stage_parameters(file, policy.parameters()));

  typename Policy::Batch batch;
  batch.resize(size, horizon, true);
  batch.trajectories = testing::read_rows<double, obs_dim>(file, "input.trajectories");
  batch.observations = testing::read_rows<double, obs_dim>(file, "input.observations");
  batch.goals = testing::read_rows<double, goal_dim>(file, "input.goals");
  batch.current_index = read_ints(file, "input.current_index");
  batch.goal_index = read_ints(file, "input.goal_index");
  batch.actions = read_ints(file, "input.actions");
  batch.trajectory_actions = read_ints(file, "input.trajectory_actions");
  REQUIRE(batch.trajectories.rows() == size * horizon);
  REQUIRE(batch.size() == size);
  REQUIRE(int(batch.trajectory_actions.size()) == size * horizon);

  policy.parameters().zero_grad();
  const double loss = policy.accumulate_gradients(batch);
  const double expected_loss = file.read_vector<double>("output.loss").at(0);
  const double loss_error = std::abs(loss - expected_loss) / std::abs(expected_loss);
  INFO("loss ", loss, " vs PyTorch's ", expected_loss);
  CHECK(loss_error < tolerance);

  // The decoded tokens come out in length-group order: longest visible sequence first, stable.
  const auto expected_decoded = testing::read_rows<double, d_model>(file, "output.decoded");
  std::vector<int> order(std::size_t(size), 0);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    return batch.current_index[std::size_t(a)] > batch.current_index[std::size_t(b)];
  });
  const auto& decoded = policy.decoded_tokens();
  REQUIRE(decoded.rows() == size);
  Rows<double, d_model> reordered(size, d_model);
  for (int n = 0; n < size; ++n) reordered.row(order[std::size_t(n)]) = decoded.row(n);
  const auto decoded_diff = difference({reordered.data(), std::size_t(reordered.size())},
                                       {expected_decoded.data(), std::size_t(expected_decoded.size())});
  CHECK(decoded_diff.relative < tolerance);

  Difference worst;
  std::string worst_name;
  for (const auto& tensor : policy.parameters().tensors()) {
    const auto expected = file.read_vector<double>("grad." + tensor.name);
    const auto actual = policy.parameters().grad_of(tensor);
    if (tensor.name == "expander.4.bias") {
      // VICReg sees only the batch-centred expander output, so the last bias's gradient is zero in exact
      // arithmetic: both sides hold rounding noise. Check that it is, in absolute terms.
      for (std::size_t i = 0; i < actual.size(); ++i) {
        CHECK(std::abs(actual[i]) < 1e-12);
        CHECK(std::abs(expected[i]) < 1e-12);
      }
      continue;
    }
    const auto d = difference(actual, expected);
    INFO("gradient of ", tensor.name, ": worst relative difference ", d.relative, ", absolute ", d.absolute);
    CHECK(d.relative < tolerance);
    if (d.relative > worst.relative) worst_name = tensor.name;
    worst.relative = std::max(worst.relative, d.relative);
    worst.absolute = std::max(worst.absolute, d.absolute);
  }
  MESSAGE(file_name, " (group size ", group_size, "): loss ", loss, ", relative difference ", loss_error,
          "; decoded tokens ", decoded_diff.relative, "; gradients: worst relative ", worst.relative, " (",
          worst_name, "), worst absolute ", worst.absolute);
  file.require_all_consumed();
}

}  // namespace

TEST_CASE("golden PyTorch: transformer policy, sequence decoding, gated fusion + VICReg (double)") {
  using Config = TinyConfig<Decoding::Sequence, GoalMixing::Gated, true>;
  for (int group_size : {32, 2})
    check_policy_fixture<Config>("transformer_policy_gated_vr.safetensors", group_size);
}

TEST_CASE("golden PyTorch: transformer policy, sequence decoding, FiLM (double)") {
  using Config = TinyConfig<Decoding::Sequence, GoalMixing::Film, false>;
  for (int group_size : {32, 1})
    check_policy_fixture<Config>("transformer_policy_film.safetensors", group_size);
}
