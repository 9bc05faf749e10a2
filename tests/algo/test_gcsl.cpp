#include <doctest/doctest.h>

#include <algorithm>
#include <filesystem>
#include <limits>

#include "gcrl/gcsl.hpp"

using namespace gcrl;
using namespace gcrl::algo;
using Env = env::Discretized<env::PointMass<env::Layout::Empty>>;

namespace {

std::filesystem::path temp_dir(const std::string& name) {
  auto dir = std::filesystem::temp_directory_path() / "gcrl_test_gcsl" / name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

gcsl::Config short_config(std::int64_t steps) {
  gcsl::Config config;
  config.total_steps = steps;
  config.explore_steps = 2'000;
  config.eval_every = 2'000;
  config.eval_episodes = 10;
  config.buffer_capacity = 500;
  config.batch_size = 64;
  config.updates_per_episode = 10;
  return config;
}

using SmallPolicy = nn::MlpPolicy<float, 2, 2, 9, 32, 32>;

// Stops being a good policy after a number of updates: its loss turns to NaN.
struct PoisonedPolicy : SmallPolicy {
  using SmallPolicy::SmallPolicy;
  int calls = 0;
  float accumulate_gradients(const Batch& batch) {
    return ++calls > 25 ? std::numeric_limits<float>::quiet_NaN() : SmallPolicy::accumulate_gradients(batch);
  }
};

// Reports one action for every row of every batch: what a collapsed policy's training looks like.
struct OneActionPredictions : SmallPolicy {
  explicit OneActionPredictions(Rng& rng) : SmallPolicy(rng) {
    Rows<float, 9> logits = Rows<float, 9>::Zero(8, 9);
    logits.col(4).setOnes();
    one_action.add(logits);
  }
  const PredictedActions<9>& batch_predictions() const { return one_action; }
  PredictedActions<9> one_action;
};

// Keeps every evaluation event.
struct EventLog {
  std::vector<EvaluationEvent> events;
  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State&) { events.push_back(event); }
};

// Rewrites a run checkpoint as the format before the prediction statistics wrote it: 6
// counters and 2 reals.
void write_older_checkpoint(const std::filesystem::path& from, const std::filesystem::path& to) {
  auto file = SafetensorsFile::load(from);
  SafetensorsWriter writer;
  for (const auto& [key, value] : file.metadata()) writer.add_metadata(key, value);
  for (const auto& [name, entry] : file.tensors()) {
    auto copy = [&](auto type) {
      auto values = file.read_vector<decltype(type)>(name);
      if (name == "counters") values.resize(6);
      if (name == "reals") values.resize(2);
      const Shape shape = name == "counters" || name == "reals" ? Shape{std::int64_t(values.size())} : entry.shape;
      writer.add(name, shape, values);
    };
    switch (entry.dtype) {
      case DType::F64: copy(double{}); break;
      case DType::F32: copy(float{}); break;
      case DType::I64: copy(std::int64_t{}); break;
      case DType::I32: copy(std::int32_t{}); break;
      case DType::U64: copy(std::uint64_t{}); break;
      case DType::U8: copy(std::uint8_t{}); break;
    }
  }
  writer.save(to);
}

struct CountingObserver {
  int evaluations = 0;
  int progress = 0;
  void on_progress(const ProgressEvent&) { ++progress; }
  template <class State>
  void on_evaluation(const EvaluationEvent&, const State&) { ++evaluations; }
};

}  // namespace

TEST_CASE("GCSL learns to reach goals on pointmass-empty, far above the random policy") {
  Env env;
  Rng rng(0);
  nn::GcslMlpPolicy<float, 2, 2, 9> policy(rng);
  gcsl::Config config;
  config.total_steps = 15'000;
  config.explore_steps = 5'000;
  config.eval_every = 5'000;
  config.eval_episodes = 50;
  config.batch_size = 128;
  config.updates_per_episode = 25;
  const auto summary = gcsl::train(env, policy, config, rng);
  Rng random_rng(99);
  const auto random = evaluate_random(env, 200, config.horizon, random_rng);
  MESSAGE("random success ", random.success_ratio, ", GCSL success ", summary.final_evaluation.success_ratio,
          " final distance ", summary.final_evaluation.final_distance);
  CHECK(random.success_ratio < 0.1);
  CHECK(summary.final_evaluation.success_ratio > random.success_ratio + 0.4);
  CHECK(summary.final_evaluation.final_distance < 0.5 * random.final_distance);
}

TEST_CASE("GCSL: an interrupted run resumed from its checkpoint ends exactly as an uninterrupted one") {
  const auto dir = temp_dir("resume");
  const auto config = short_config(6'000);
  Env env_a, env_b;

  Rng rng_a(5);
  SmallPolicy uninterrupted(rng_a);
  gcsl::train(env_a, uninterrupted, config, rng_a);

  Rng rng_b(5);
  SmallPolicy first_half(rng_b);
  auto half = config;
  half.total_steps = 4'000;
  CheckpointWriter checkpoint(dir / "checkpoint.safetensors");
  gcsl::train(env_b, first_half, half, rng_b, checkpoint);
  write_older_checkpoint(dir / "checkpoint.safetensors", dir / "older.safetensors");

  // The older format (before the prediction statistics) resumes exactly too.
  for (const char* name : {"checkpoint.safetensors", "older.safetensors"}) {
    CAPTURE(name);
    Rng fresh(12345);  // whatever the caller's state, the checkpoint's is used
    SmallPolicy resumed(fresh);
    EventLog log;
    const auto summary = gcsl::train(env_b, resumed, config, fresh, log, dir / name);
    CHECK(summary.steps == 6'000);
    const auto a = uninterrupted.parameters().values();
    const auto b = resumed.parameters().values();
    CHECK(std::equal(a.begin(), a.end(), b.begin()));
    REQUIRE(!log.events.empty());
    CHECK(log.events.back().batch_distinct_actions >= 1.0);
  }
}

TEST_CASE("GCSL: each evaluation reports what the training batches predicted since the last one") {
  Env env;
  auto config = short_config(16'000);
  config.explore_steps = 4'000;
  config.buffer_capacity = 2'000;
  config.batch_size = 128;
  config.updates_per_episode = 25;
  Rng rng(9);
  SmallPolicy policy(rng);
  EventLog log;
  gcsl::train(env, policy, config, rng, log);
  REQUIRE(log.events.size() == 9);  // steps 0, 2k, ..., 16k
  CHECK(log.events[0].batch_distinct_actions == 0.0);  // no update yet
  CHECK(log.events[0].batch_top_action_share == 0.0);
  for (std::size_t i = 1; i < log.events.size(); ++i) {
    CAPTURE(i);
    CHECK(log.events[i].batch_distinct_actions >= 1.0);
    CHECK(log.events[i].batch_distinct_actions <= 9.0);
    CHECK(log.events[i].batch_top_action_share > 1.0 / 9.0);
    CHECK(log.events[i].batch_top_action_share <= 1.0);
  }
  // Trained (measured: success 0.8, 4.26 distinct actions per batch, top share 0.50), its
  // predictions follow the goals; the one-action policy below stays at 1 and 100%.
  const auto& trained = log.events.back();
  REQUIRE(trained.result.success_ratio >= 0.5);
  CHECK(trained.batch_distinct_actions >= 3.0);
  CHECK(trained.batch_top_action_share < 0.75);

  Rng collapsed_rng(9);
  OneActionPredictions collapsed(collapsed_rng);
  EventLog collapsed_log;
  gcsl::train(env, collapsed, config, collapsed_rng, collapsed_log);
  for (std::size_t i = 1; i < collapsed_log.events.size(); ++i) {
    CHECK(collapsed_log.events[i].batch_distinct_actions == 1.0);
    CHECK(collapsed_log.events[i].batch_top_action_share == 1.0);
  }
}

TEST_CASE("GCSL: a checkpoint of another policy or config is refused and changes nothing") {
  const auto dir = temp_dir("refuse");
  Env env;
  Rng rng(1);
  SmallPolicy policy(rng);
  CheckpointWriter checkpoint(dir / "checkpoint.safetensors");
  gcsl::train(env, policy, short_config(2'000), rng, checkpoint);

  nn::MlpPolicy<float, 2, 2, 9, 32, 16> other(rng);
  const auto before = other.parameters().values()[0];
  CHECK_THROWS_WITH_AS(gcsl::train(env, other, short_config(4'000), rng, NoObserver{}, dir / "checkpoint.safetensors"),
                       doctest::Contains("policy.net.2.weight"), gcrl::Error);
  CHECK(other.parameters().values()[0] == before);
  auto bigger = short_config(4'000);
  bigger.buffer_capacity = 1000;
  CHECK_THROWS_WITH_AS(gcsl::train(env, policy, bigger, rng, NoObserver{}, dir / "checkpoint.safetensors"),
                       doctest::Contains("buffer capacity"), gcrl::Error);
}

TEST_CASE("GCSL: load_acting_weights reads the network that acts, and refuses another model unchanged") {
  const auto dir = temp_dir("acting");
  Env env;
  Rng rng(2);
  nn::TargetNetworkPolicy<SmallPolicy> trained(rng);
  CheckpointWriter checkpoint(dir / "checkpoint.safetensors");
  gcsl::train(env, trained, short_config(4'000), rng, checkpoint);
  const auto target = trained.target_parameters().values();
  const auto online = trained.parameters().values();
  CHECK(std::vector<float>(target.begin(), target.end()) != std::vector<float>(online.begin(), online.end()));

  Rng other_rng(3);
  nn::TargetNetworkPolicy<SmallPolicy> with_target(other_rng);
  CHECK(gcsl::load_acting_weights(dir / "checkpoint.safetensors", with_target) == 4'000);
  const auto loaded = with_target.target_parameters().values();
  CHECK(std::equal(loaded.begin(), loaded.end(), target.begin(), target.end()));
  SmallPolicy plain(other_rng);  // without a target, the checkpoint's online weights act
  gcsl::load_acting_weights(dir / "checkpoint.safetensors", plain);
  CHECK(std::equal(plain.parameters().values().begin(), plain.parameters().values().end(), online.begin(), online.end()));

  nn::MlpPolicy<float, 2, 2, 9, 32, 16> other(other_rng);
  const auto before = other.parameters().values()[0];
  CHECK_THROWS_AS(gcsl::load_acting_weights(dir / "checkpoint.safetensors", other), gcrl::Error);
  CHECK(other.parameters().values()[0] == before);
  CHECK_THROWS_WITH_AS(gcsl::load_acting_weights(dir / "nothing.safetensors", plain), doctest::Contains("nothing"),
                       gcrl::Error);
}

TEST_CASE("GCSL: a NaN loss stops training with the step named; the last good checkpoint stays") {
  const auto dir = temp_dir("nan");
  Env env;
  Rng rng(2);
  PoisonedPolicy policy(rng);
  auto config = short_config(8'000);
  config.eval_every = 1'000;
  config.start_policy_steps = 900;
  CheckpointWriter checkpoint(dir / "checkpoint.safetensors");
  CountingObserver counter;
  Observers both(checkpoint, counter);
  CHECK_THROWS_WITH_AS(gcsl::train(env, policy, config, rng, both), doctest::Contains("at gradient step 26"),
                       gcrl::Error);
  CHECK(counter.evaluations == 2);  // at steps 0 and 1000; the NaN came at step 1050
  CHECK(std::filesystem::exists(dir / "checkpoint.safetensors"));
  CHECK_FALSE(std::filesystem::exists(dir / "checkpoint.safetensors.tmp"));
}

TEST_CASE("GCSL: invalid configurations are refused") {
  Env env;
  Rng rng(3);
  SmallPolicy policy(rng);
  auto config = short_config(1'000);
  config.batch_size = 0;
  CHECK_THROWS_WITH_AS(gcsl::train(env, policy, config, rng), doctest::Contains("batch_size"), gcrl::Error);
  config = short_config(1'000);
  config.learning_rate = -1;
  CHECK_THROWS_AS(gcsl::train(env, policy, config, rng), gcrl::Error);
}
