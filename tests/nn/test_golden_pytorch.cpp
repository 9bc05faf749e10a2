// Golden values from PyTorch (scripts/make_golden_fixtures writes tests/fixtures/): the MLP's
// logits, cross-entropy, every parameter and input gradient, and three Adam / AdamW steps.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <string>

#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/losses.hpp"
#include "gcrl/nn/mlp.hpp"
#include "gcrl/nn/mlp_policy.hpp"

using namespace gcrl;
using namespace gcrl::nn;

namespace {

const std::string fixtures = GCRL_FIXTURE_DIR;

// |a − b| ≤ 1e-5·|b|; entries near zero are judged against a tenth of the tensor's largest.
void check_close(std::span<const float> actual, std::span<const float> expected, const std::string& what) {
  REQUIRE(actual.size() == expected.size());
  float scale = 0;
  for (float e : expected) scale = std::max(scale, std::abs(e));
  int bad = 0;
  float worst = 0;
  for (std::size_t i = 0; i < actual.size(); ++i) {
    const float error = std::abs(actual[i] - expected[i]);
    const float allowed = 1e-5f * std::max(std::abs(expected[i]), 0.1f * scale);
    if (error > allowed) ++bad;
    worst = std::max(worst, error / std::max(std::abs(expected[i]), 0.1f * scale));
  }
  INFO(what, ": worst relative error ", worst);
  CHECK(bad == 0);
}

template <class Act>
void check_fixture(const std::string& file_name, bool decoupled_decay, double weight_decay) {
  auto file = SafetensorsFile::load(fixtures + "/" + file_name);
  using Net = Mlp<float, Act, 5, 16, 8, 4>;
  ParameterArena<float> arena(Net::arena_size);
  Net net(arena, "net");
  commit_parameters(arena, stage_parameters(file, arena));

  const auto observations = file.read_vector<float>("input.observations");
  const auto goals = file.read_vector<float>("input.goals");
  const auto targets64 = file.read_vector<std::int64_t>("input.targets");
  const std::vector<int> targets(targets64.begin(), targets64.end());
  const int batch = static_cast<int>(targets.size());
  Rows<float, 5> x(batch, 5);
  for (int b = 0; b < batch; ++b) {
    for (int i = 0; i < 3; ++i) x(b, i) = observations[std::size_t(b * 3 + i)];
    for (int i = 0; i < 2; ++i) x(b, 3 + i) = goals[std::size_t(b * 2 + i)];
  }

  typename Net::Workspace ws;
  const auto& logits = net.forward(x, ws);
  check_close({logits.data(), std::size_t(logits.size())}, file.read_vector<float>("output.logits"), "logits");
  arena.zero_grad();
  const float loss = softmax_cross_entropy<float, 4>(logits, targets, ws.output_gradient());
  CHECK(loss == doctest::Approx(file.read_vector<float>("output.loss")[0]).epsilon(1e-5));
  Rows<float, 5> dx;
  net.backward(x, ws, &dx);
  check_close({dx.data(), std::size_t(dx.size())}, file.read_vector<float>("grad.input"), "input gradient");
  for (const auto& tensor : arena.tensors())
    check_close(arena.grad_of(tensor), file.read_vector<float>("grad." + tensor.name), "gradient of " + tensor.name);

  // Three optimizer steps on the same batch, in double as the fixture took them: exact to 1e-12.
  using Net64 = Mlp<double, Act, 5, 16, 8, 4>;
  ParameterArena<double> arena64(Net64::arena_size);
  Net64 net64(arena64, "net");
  commit_parameters(arena64, stage_parameters(file, arena64, "f64."));
  const Rows<double, 5> x64 = x.template cast<double>();
  typename Net64::Workspace ws64;
  AdamConfig config{1e-2, 0.9, 0.999, 1e-8, weight_decay};
  Adam<double> adam(arena64, config);
  AdamW<double> adamw(arena64, config);
  for (int step = 1; step <= 3; ++step) {
    arena64.zero_grad();
    softmax_cross_entropy<double, 4>(net64.forward(x64, ws64), targets, ws64.output_gradient());
    net64.backward(x64, ws64, nullptr);
    if (decoupled_decay)
      adamw.step(arena64);
    else
      adam.step(arena64);
    for (const auto& tensor : arena64.tensors()) {
      const auto expected = file.read_vector<double>("f64.step" + std::to_string(step) + "." + tensor.name);
      const auto actual = arena64.value_of(tensor);
      double worst = 0;
      for (std::size_t i = 0; i < expected.size(); ++i) worst = std::max(worst, std::abs(actual[i] - expected[i]));
      INFO("step ", step, " ", tensor.name);
      CHECK(worst < 1e-12);
    }
  }
}

}  // namespace

TEST_CASE("golden PyTorch: ReLU MLP, cross-entropy, gradients and Adam (L2 decay) steps") {
  check_fixture<ReLU>("mlp_relu_adam.safetensors", false, 0.01);
}

TEST_CASE("golden PyTorch: Tanh MLP, cross-entropy, gradients and AdamW steps") {
  check_fixture<Tanh>("mlp_tanh_adamw.safetensors", true, 0.1);
}

TEST_CASE("golden PyTorch: the MLP policy loads a PyTorch state_dict and gives its logits") {
  auto file = SafetensorsFile::load(fixtures + "/mlp_relu_adam.safetensors");
  Rng rng(0);
  MlpPolicy<float, 3, 2, 4, 16, 8> policy(rng);
  commit_parameters(policy.parameters(), stage_parameters(file, policy.parameters()));
  const auto observations = file.read_vector<float>("input.observations");
  const auto goals = file.read_vector<float>("input.goals");
  const auto expected = file.read_vector<float>("output.logits");
  for (int b = 0; b < 6; ++b) {
    Vec<double, 3> observation(observations[std::size_t(3 * b)], observations[std::size_t(3 * b + 1)],
                               observations[std::size_t(3 * b + 2)]);
    Vec<double, 2> goal(goals[std::size_t(2 * b)], goals[std::size_t(2 * b + 1)]);
    const auto& logits = policy.logits(observation, goal);
    check_close({logits.data(), 4}, std::span<const float>(expected.data() + 4 * b, 4), "policy logits");
  }
}
