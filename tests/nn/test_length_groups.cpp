// Length groups (gcrl/nn/length_groups.hpp), and the benchmark's S-size model run by length
// groups against the padded batch: the positions the grouped step skips cannot change its
// loss or any gradient.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "../../benchmarks/gcsl_encoder_decoder.hpp"
#include "gcrl/core/error.hpp"
#include "gcrl/nn/length_groups.hpp"

using namespace gcrl;

TEST_CASE("length groups: longest first, ties in batch order, the last group short") {
  const std::vector<int> visible = {3, 5, 5, 1, 4, 5, 2};
  nn::LengthGroups groups;
  groups.assign(visible, 3);
  REQUIRE(groups.groups() == 3);
  const std::vector<std::vector<int>> expected = {{1, 2, 5}, {4, 0, 6}, {3}};
  const int longest[] = {5, 4, 1};
  for (int g = 0; g < 3; ++g) {
    const auto members = groups.members(g);
    CHECK(std::vector<int>(members.begin(), members.end()) == expected[std::size_t(g)]);
    CHECK(groups.size(g) == int(expected[std::size_t(g)].size()));
    CHECK(groups.longest(g) == longest[g]);
  }
  groups.assign(visible, 100);  // one group of everything
  CHECK(groups.groups() == 1);
  CHECK(groups.size(0) == 7);
  CHECK_THROWS_AS(groups.assign(visible, 0), Error);
}

namespace {
using Padded = bench::GcslEncoderDecoder<double, 0, 0.0>;

Padded::Batch random_batch(int size, Rng& rng, const std::vector<int>& last_visible) {
  Padded::Batch batch;
  batch.states.resize(size * Padded::states, Padded::obs);
  batch.goals.resize(size, Padded::goal);
  for (Eigen::Index i = 0; i < batch.states.size(); ++i) batch.states.data()[i] = rng.normal();
  for (Eigen::Index i = 0; i < batch.goals.size(); ++i) batch.goals.data()[i] = rng.normal();
  batch.padding.assign(std::size_t(size) * Padded::length, 1);
  for (int r = 0; r < size; ++r) {
    for (int t = 0; t <= last_visible[std::size_t(r)]; ++t) batch.padding[std::size_t(r * Padded::length + t)] = 0;
    batch.padding[std::size_t(r * Padded::length + Padded::states)] = 0;
  }
  for (int r = 0; r < size; ++r) batch.actions.push_back(int(rng.below(Padded::actions)));
  return batch;
}

// The loss and gradients of one step of `Model` with `reference`'s weights.
template <class Model>
double step_with(const ParameterArena<double>& reference, const Padded::Batch& batch, std::vector<double>& grads) {
  Rng rng(1);
  ParameterArena<double> arena(Model::arena_size);
  Model model(arena, rng, false);
  arena.copy_values_from(reference);
  arena.zero_grad();
  const double loss = model.step(batch);
  grads.assign(arena.grads().begin(), arena.grads().end());
  return loss;
}

void check_same_step(const std::vector<double>& grads, double loss, const std::vector<double>& reference_grads,
                     double reference_loss) {
  double worst = 0.0, scale = 0.0;
  for (std::size_t i = 0; i < grads.size(); ++i) {
    worst = std::max(worst, std::abs(grads[i] - reference_grads[i]));
    scale = std::max(scale, std::abs(reference_grads[i]));
  }
  CHECK(scale > 0.0);
  CHECK(worst < 1e-12 * scale);
  CHECK(loss == doctest::Approx(reference_loss).epsilon(1e-12));
}

template <int GroupSize>
void check_grouped_equals_padded(const ParameterArena<double>& weights, const Padded::Batch& batch,
                                 const std::vector<double>& padded_grads, double padded_loss) {
  std::vector<double> grads;
  const double loss = step_with<bench::GcslEncoderDecoder<double, GroupSize, 0.0>>(weights, batch, grads);
  INFO("group size ", GroupSize);
  check_same_step(grads, loss, padded_grads, padded_loss);
}
}  // namespace

TEST_CASE("S-size model: the grouped step gives the padded batch's loss and gradients") {
  Rng rng(3);
  ParameterArena<double> weights(Padded::arena_size);
  Padded model(weights, rng);
  // Visible prefixes from one state to all fifty, repeated lengths included.
  const std::vector<int> last_visible = {0, 48, 12, 12, 49, 3, 30, 7, 0, 25};
  const auto batch = random_batch(int(last_visible.size()), rng, last_visible);
  std::vector<double> padded_grads;
  const double padded_loss = step_with<Padded>(weights, batch, padded_grads);
  check_grouped_equals_padded<1>(weights, batch, padded_grads, padded_loss);
  check_grouped_equals_padded<3>(weights, batch, padded_grads, padded_loss);
  check_grouped_equals_padded<32>(weights, batch, padded_grads, padded_loss);

  // What the grouped step rests on: in the padded batch, the states the mask hides take no part.
  auto changed = batch;
  for (int r = 0; r < int(last_visible.size()); ++r)
    for (int t = last_visible[std::size_t(r)] + 1; t < Padded::states; ++t)
      changed.states.row(r * Padded::states + t).setConstant(1e3);
  std::vector<double> changed_grads;
  const double changed_loss = step_with<Padded>(weights, changed, changed_grads);
  check_same_step(changed_grads, changed_loss, padded_grads, padded_loss);
}

TEST_CASE("S-size model: the grouped step refuses a mask that is not a hindsight prefix") {
  Rng rng(4);
  ParameterArena<double> weights(Padded::arena_size);
  Padded model(weights, rng);
  auto batch = random_batch(2, rng, {5, 9});
  ParameterArena<double> arena(Padded::arena_size);
  bench::GcslEncoderDecoder<double, 2, 0.0> grouped(arena, rng, false);
  batch.padding[std::size_t(Padded::length + 20)] = 0;  // s_20 of sequence 1 after hidden states
  CHECK_THROWS_WITH_AS(grouped.step(batch), doctest::Contains("after a hidden state"), Error);
  batch.padding[std::size_t(Padded::length + 20)] = 1;
  batch.padding[std::size_t(Padded::states)] = 1;  // sequence 0's goal hidden
  CHECK_THROWS_WITH_AS(grouped.step(batch), doctest::Contains("goal visible"), Error);
}
