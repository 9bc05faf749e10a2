#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <vector>

#include "gcrl/core/categorical.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/predicted_actions.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/core/whole_file.hpp"
#include "../file_helpers.hpp"

using namespace gcrl;

TEST_CASE("Rng: seeded, reproducible, and its state round-trips") {
  Rng a(42), b(42), c(43);
  for (int i = 0; i < 100; ++i) CHECK(a() == b());
  CHECK(a() != c());
  const auto state = a.state();
  const auto next = a();
  a.set_state(state);
  CHECK(a() == next);
}

TEST_CASE("Rng: uniform, below and normal have the right moments") {
  Rng rng(1);
  constexpr int n = 200'000;
  double sum = 0, sum_sq = 0, normal_sum = 0, normal_sq = 0;
  std::vector<int> counts(7, 0);
  int outside = 0;
  for (int i = 0; i < n; ++i) {
    const double u = rng.uniform();
    outside += u < 0.0 || u >= 1.0;
    sum += u;
    sum_sq += u * u;
    ++counts[std::size_t(rng.below(7))];
    const double z = rng.normal();
    normal_sum += z;
    normal_sq += z * z;
  }
  CHECK(outside == 0);
  CHECK(sum / n == doctest::Approx(0.5).epsilon(0.01));
  CHECK(sum_sq / n - (sum / n) * (sum / n) == doctest::Approx(1.0 / 12).epsilon(0.02));
  for (int c : counts) CHECK(double(c) / n == doctest::Approx(1.0 / 7).epsilon(0.03));
  CHECK(std::abs(normal_sum / n) < 0.01);
  CHECK(normal_sq / n == doctest::Approx(1.0).epsilon(0.02));
}

TEST_CASE("categorical: sampling follows the softmax; entropy and argmax") {
  Rng rng(2);
  RowVec<double, 3> logits(0.0, std::log(2.0), std::log(5.0));  // probabilities 1/8, 2/8, 5/8
  std::vector<int> counts(3, 0);
  constexpr int n = 160'000;
  for (int i = 0; i < n; ++i) ++counts[std::size_t(sample_softmax(logits, rng))];
  CHECK(double(counts[0]) / n == doctest::Approx(1.0 / 8).epsilon(0.03));
  CHECK(double(counts[1]) / n == doctest::Approx(2.0 / 8).epsilon(0.03));
  CHECK(double(counts[2]) / n == doctest::Approx(5.0 / 8).epsilon(0.03));
  CHECK(argmax(logits) == 2);
  const double p[3] = {1.0 / 8, 2.0 / 8, 5.0 / 8};
  CHECK(softmax_entropy(logits) == doctest::Approx(-(p[0] * std::log(p[0]) + p[1] * std::log(p[1]) + p[2] * std::log(p[2]))));
  RowVec<double, 9> uniform = RowVec<double, 9>::Constant(3.0);
  CHECK(softmax_entropy(uniform) == doctest::Approx(std::log(9.0)));
  CHECK(select_action(logits, ActionMode::Greedy, rng) == 2);
}

TEST_CASE("PredictedActions: the argmax of each row, its distinct actions and the top share") {
  PredictedActions<3> predicted;
  CHECK(predicted.rows() == 0);
  CHECK(predicted.distinct() == 0);
  CHECK(predicted.top_share() == 0.0);
  Rows<float, 3> logits(4, 3);
  logits << 0.1f, 2.0f, -1.0f,  //
      3.0f, 0.0f, 0.0f,         //
      -5.0f, 1.0f, 0.5f,        //
      0.0f, 0.0f, 0.2f;
  predicted.add(logits);
  CHECK(predicted.count(0) == 1);
  CHECK(predicted.count(1) == 2);
  CHECK(predicted.count(2) == 1);
  CHECK(predicted.distinct() == 3);
  CHECK(predicted.top_share() == doctest::Approx(0.5));
  PredictedActions<3> collapsed;
  Rows<float, 3> same(5, 3);
  same.setZero();
  same.col(2).setConstant(1.0f);
  collapsed.add(same);
  CHECK(collapsed.distinct() == 1);
  CHECK(collapsed.top_share() == 1.0);
  predicted.add(collapsed);  // merging counts (two threads' halves)
  CHECK(predicted.rows() == 9);
  CHECK(predicted.count(2) == 6);
  CHECK(predicted.top_share() == doctest::Approx(6.0 / 9.0));
  predicted.clear();
  CHECK(predicted.rows() == 0);
}

TEST_CASE("parameter arena: aligned named tensors, overflow is an error") {
  using Arena = ParameterArena<float>;
  Arena arena(Arena::footprint(10) + Arena::footprint(3));
  auto a = arena.take("a", {2, 5});
  auto b = arena.take("b", {3});
  CHECK(reinterpret_cast<std::uintptr_t>(a.value) % 64 == 0);
  CHECK(reinterpret_cast<std::uintptr_t>(b.value) % 64 == 0);
  CHECK(reinterpret_cast<std::uintptr_t>(b.grad) % 64 == 0);
  CHECK(arena.parameter_count() == 13);
  CHECK(arena.find("b")->offset == Arena::footprint(10));
  CHECK(arena.find("c") == nullptr);
  CHECK_THROWS_WITH_AS(arena.take("c", {1}), doctest::Contains("overflow while adding 'c'"), gcrl::Error);
  b.grad[0] = 5;
  arena.zero_grad();
  CHECK(b.grad[0] == 0);
}

TEST_CASE("parameter arena replica: the shared values, gradients of its own, the same tensors in order") {
  using Arena = ParameterArena<float>;
  Arena arena(Arena::footprint(10) + Arena::footprint(3));
  auto a = arena.take("a", {2, 5});
  auto b = arena.take("b", {3});
  Arena replica(arena, Arena::SharedValues{});
  auto ra = replica.take("a", {2, 5});
  CHECK(ra.value == a.value);  // the same memory, not a copy
  CHECK(ra.grad != a.grad);
  ra.grad[0] = 7;
  CHECK(a.grad[0] == 0);
  a.value[3] = 2.5f;
  CHECK(replica.values()[3] == 2.5f);
  CHECK_THROWS_WITH_AS(replica.take("c", {3}), doctest::Contains("not the shared arena's next tensor"), gcrl::Error);
  CHECK_THROWS_AS(replica.take("b", {4}), gcrl::Error);  // right name, wrong size
  CHECK(replica.take("b", {3}).value == b.value);
}

TEST_CASE("Rows falls back to column-major for one column") {
  CHECK(Rows<float, 4>::IsRowMajor);
  CHECK_FALSE(Rows<float, 1>::IsRowMajor);
}

TEST_CASE("whole files: a finished write replaces the file; a failed one keeps the old file and no temporary") {
  const auto path = gcrl::testing::temp_file("gcrl_test_core", "whole.txt");
  gcrl::replace_file_with_text(path, "first");
  gcrl::replace_file_with_text(path, "second");
  CHECK(gcrl::testing::read_bytes(path) == "second");

  const auto message = gcrl::testing::error_of([&] {
    gcrl::replace_file_by_stream(path, [](std::ostream& out) {
      out << "half of a third";
      throw gcrl::Error("interrupted");
    });
  });
  CHECK(message == "gcrl: interrupted");
  CHECK(gcrl::testing::read_bytes(path) == "second");
  CHECK_FALSE(std::filesystem::exists(path.string() + ".tmp"));

  const auto missing_folder = path.parent_path() / "no_such_folder" / "file.txt";
  CHECK(gcrl::testing::error_of([&] { gcrl::replace_file_with_text(missing_folder, "x"); })
            .find("cannot open") != std::string::npos);
}
