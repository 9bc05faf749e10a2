// make_dataset: D4RL's recipe for the gym-MuJoCo datasets (Fu et al. 2020, §5 and appendix),
// on gcrl's own ports of the environments.
//
//   make_dataset --env hopper --out datasets               (1M training steps, 1M-row datasets)
//   make_dataset --resume datasets/hopper-sac              (continues an interrupted run)
//   make_dataset --inspect datasets/hopper_medium-gcrl.hdf5 (loads a file with the reader, summarises it)
//
// 1. Trains SAC (sac_program.hpp, 256-unit networks, the usual defaults) for --train-steps
//    steps: the expert is the final agent. The run lives in OUT/ENV-sac (curve.csv, checkpoints,
//    agent.safetensors) and keeps a snapshot of the actor at every evaluation
//    (OUT/ENV-sac/snapshots/actor-STEP.safetensors), because "medium" is defined by the final
//    expert's return, which is known only at the end: it cannot be picked online.
// 2. Measures gcrl's own reference returns for the port: the uniform random policy's and the
//    expert's (its deterministic policy tanh(μ)), --reference-episodes episodes each.
// 3. Medium: the snapshot whose evaluation return (the curve's, --eval-episodes episodes) is
//    closest to one third of the expert's measured return, among the evaluations after the
//    first update (earlier ones are the untrained network).
// 4. Writes, in D4RL's HDF5 layout (data/d4rl_hdf5.hpp), OUT/ENV_DATASET-gcrl.hdf5 for
//    expert:        --transitions rows of the expert's rollouts, actions sampled from its
//                   tanh-Gaussian as D4RL did; episodes end at a fall (terminals) or after 1000
//                   steps (timeouts), and the file is cut at exactly --transitions rows;
//    medium:        the same with the medium snapshot;
//    medium-replay: the replay buffer's transitions up to the medium snapshot's step (the buffer
//                   holds the whole run: its capacity is --train-steps), in order, with the
//                   training episodes' terminals and timeouts; no infos/qpos, infos/qvel.
//    and OUT/ENV_reference-gcrl.json: the reference returns, the medium choice and a summary
//    of each dataset (rows, episodes, mean return, normalised score on gcrl's references).
// Each dataset is written whole or not at all; a resumed run skips the files already written.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "gcrl/data/d4rl_hdf5.hpp"
#include "gcrl/data/normalized_score.hpp"
#include "gcrl/data/offline_dataset.hpp"
#include "sac_program.hpp"

namespace {

using examples::CommandLine;
namespace data = gcrl::data;
namespace sac = gcrl::algo::sac;

const char* const usage = R"(usage: make_dataset [options]
  --env NAME              hopper | halfcheetah | walker2d            (default hopper)
  --out DIR               folder of the datasets                     (default datasets)
  --train-steps N         SAC training steps for the expert          (default 1000000)
  --transitions N         rows of the expert and medium datasets     (default 1000000)
  --seed S                random seed                                (default 0)
  --eval-every N          steps between evaluations (and snapshots)  (default 5000)
  --eval-episodes N       deterministic episodes per evaluation      (default 10)
  --warmup N              uniform random actions, no updates, before (default 10000)
  --save-every N          steps between checkpoints, a multiple of
                          --eval-every; 0: at every evaluation       (default 0)
  --reference-episodes N  episodes of the random and expert returns  (default 100)
  --threads N             threads for the matrix products            (default 1)
  --resume RUN            continue the run in RUN (OUT/ENV-sac)
  --inspect FILE          load a dataset with the reader and describe it
  --quiet                 no progress line
  --help                  this text
)";

// A random stream of its own for each phase after training, so a resumed run that skips a
// finished phase leaves the others as they were.
gcrl::Rng phase_rng(std::uint64_t seed, std::uint64_t phase) { return gcrl::Rng(seed ^ (0x9e3779b97f4a7c15ULL * phase)); }

class PhaseProgress {
 public:
  PhaseProgress(bool quiet, std::string label, std::int64_t total)
      : quiet_(quiet), label_(std::move(label)), total_(total) {}
  void update(std::int64_t done) {
    if (quiet_ || !line_.due(done >= total_)) return;
    line_.draw("make_dataset: %s %5.1f%% (%lld/%lld)", label_.c_str(),
               total_ > 0 ? 100.0 * double(done) / double(total_) : 100.0, static_cast<long long>(done),
               static_cast<long long>(total_));
    if (done >= total_) line_.finish();
  }

 private:
  bool quiet_;
  std::string label_;
  std::int64_t total_;
  gcrl::algo::StatusLine line_;
};

// `rows` transitions of the agent's sampled policy, whole episodes back to back, the last one cut.
template <class Env, class Agent>
data::OfflineDataset<float> rollouts(Agent& agent, std::int64_t rows, gcrl::Rng& rng, PhaseProgress& progress) {
  data::OfflineDatasetBuilder<float> builder({Env::obs_dim, Env::action_dim, true, Env::nq, Env::nv});
  Env env;
  auto observation = env.reset(rng);
  while (builder.size() < rows) {
    const typename Env::Qpos qpos = env.qpos();  // the state the action is taken in (D4RL's infos/qpos)
    const typename Env::Qvel qvel = env.qvel();
    const auto action = agent.act(observation, rng);
    const auto step = env.step(sac::to_env_action<Env>(action));
    builder.add_transition(observation, action, float(step.reward), step.observation, step.terminated,
                           step.truncated, qpos, qvel);
    observation = step.terminated || step.truncated ? env.reset(rng) : step.observation;
    if (builder.size() % 1000 == 0 && builder.size() < rows) progress.update(builder.size());
  }
  progress.update(builder.size());
  return builder.build();
}

// The first `rows` transitions of the run's replay buffer, with the training episodes' ends.
template <class Buffer>
data::OfflineDataset<float> replay_transitions(const Buffer& buffer, std::int64_t rows,
                                               const sac_program::EpisodeEnds& ends, int obs_dim, int action_dim) {
  if (buffer.transitions_added() != buffer.size() || buffer.size() < rows)
    throw gcrl::Error("the replay buffer does not hold the run's first " + std::to_string(rows) + " transitions (it holds " +
                      std::to_string(buffer.size()) + " of " + std::to_string(buffer.transitions_added()) + ")");
  std::vector<std::uint8_t> timeout(std::size_t(rows), 0);
  for (std::size_t e = 0; e < ends.steps.size(); ++e)
    if (ends.steps[e] <= rows && (ends.flags[e] & 2)) timeout[std::size_t(ends.steps[e] - 1)] = 1;
  data::OfflineDatasetBuilder<float> builder({obs_dim, action_dim, true, 0, 0});
  for (std::int64_t i = 0; i < rows; ++i)
    builder.add_transition(buffer.observation(i).transpose(), buffer.action(i).transpose(), buffer.reward(i),
                           buffer.next_observation(i).transpose(), buffer.terminated(i), timeout[std::size_t(i)] != 0);
  return builder.build();
}

struct DatasetSummary {
  std::string name, file;
  std::int64_t rows = 0, episodes = 0, step = 0;  // step: of the policy (medium-replay: the buffer's end)
  double mean_return = 0.0;                       // of the complete episodes
  bool skipped = false;                           // already written by an earlier session
};

DatasetSummary summarize(const data::OfflineDataset<float>& dataset) {
  DatasetSummary summary;
  summary.rows = dataset.size();
  double sum = 0.0;
  for (const auto& episode : dataset.episodes()) {
    if (!episode.complete()) continue;
    sum += episode.episode_return;
    ++summary.episodes;
  }
  summary.mean_return = summary.episodes > 0 ? sum / double(summary.episodes) : std::nan("");
  return summary;
}

// FNV-1a over the bytes of every array: equal digests, equal data (HDF5 files that hold the
// same data need not be equal byte for byte: they carry creation times).
class Digest {
 public:
  template <class Matrix>
  void add(const Matrix& values) {
    const auto* bytes = reinterpret_cast<const unsigned char*>(values.data());
    for (std::size_t i = 0; i < std::size_t(values.size()) * sizeof(*values.data()); ++i)
      hash_ = (hash_ ^ bytes[i]) * 0x100000001b3ULL;
  }
  std::uint64_t value() const { return hash_; }

 private:
  std::uint64_t hash_ = 0xcbf29ce484222325ULL;
};

// Describes a dataset file as the reader sees it, one "key: value" a line. discontinuities
// counts the rows without an end flag whose next observation is not the next row's
// observation: an episode boundary the flags missed (0 for a well-formed file).
int inspect(const std::string& path) {
  const auto dataset = data::read_d4rl_hdf5<float>(path);
  const auto summary = summarize(dataset);
  std::int64_t terminals = 0, timeouts = 0, discontinuities = 0;
  for (Eigen::Index i = 0; i < dataset.size(); ++i) {
    terminals += dataset.terminals()[i];
    timeouts += dataset.timeouts()[i];
    if (dataset.has_next_observations() && i + 1 < dataset.size() && !dataset.terminals()[i] &&
        !dataset.timeouts()[i] && dataset.next_observations().row(i) != dataset.observations().row(i + 1))
      ++discontinuities;
  }
  Digest digest;
  digest.add(dataset.observations());
  digest.add(dataset.actions());
  digest.add(dataset.rewards());
  digest.add(dataset.terminals());
  digest.add(dataset.timeouts());
  if (dataset.has_next_observations()) digest.add(dataset.next_observations());
  if (dataset.has_qpos()) digest.add(dataset.qpos());
  if (dataset.has_qvel()) digest.add(dataset.qvel());
  std::printf("file: %s\nrows: %lld\nobs_dim: %lld\nact_dim: %lld\nnext_observations: %s\nqpos: %lld\nqvel: %lld\n"
              "terminals: %lld\ntimeouts: %lld\ncomplete_episodes: %lld\nmean_return: %.6f\ndiscontinuities: %lld\n"
              "digest: %016llx\n",
              path.c_str(), static_cast<long long>(summary.rows), static_cast<long long>(dataset.obs_dim()),
              static_cast<long long>(dataset.act_dim()), dataset.has_next_observations() ? "yes" : "no",
              static_cast<long long>(dataset.has_qpos() ? dataset.qpos().cols() : 0),
              static_cast<long long>(dataset.has_qvel() ? dataset.qvel().cols() : 0), static_cast<long long>(terminals),
              static_cast<long long>(timeouts), static_cast<long long>(summary.episodes), summary.mean_return,
              static_cast<long long>(discontinuities), static_cast<unsigned long long>(digest.value()));
  for (const auto& [key, value] : data::read_d4rl_metadata(path)) {
    std::printf("metadata/%s: ", key.c_str());
    std::visit([](const auto& v) {
      if constexpr (std::is_same_v<std::decay_t<decltype(v)>, std::string>)
        std::printf("%s\n", v.c_str());
      else if constexpr (std::is_same_v<std::decay_t<decltype(v)>, double>)
        std::printf("%.6f\n", v);
      else
        std::printf("%lld\n", static_cast<long long>(v));
    }, value);
  }
  return 0;
}

std::string json_number(double value) {
  if (!std::isfinite(value)) return "null";
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.6f", value);
  return buffer;
}

template <class Env>
int run(const CommandLine& cli) {
  using Agent = gcrl::sac::AgentOf<Env>;
  sac_program::Settings settings = sac_program::read_settings(cli, "train-steps");
  auto& config = settings.config;
  if (config.warmup_steps >= config.total_steps)
    cli.fail("--warmup (" + std::to_string(config.warmup_steps) + ") must be below --train-steps (" +
             std::to_string(config.total_steps) + "): the medium policy is picked among trained snapshots");
  config.buffer_capacity = std::max<std::int64_t>(config.total_steps, config.batch_size);  // the whole run
  const std::int64_t transitions = cli.integer("transitions", 1);
  const int reference_episodes = static_cast<int>(cli.integer("reference-episodes", 1));
  const std::filesystem::path out = cli.text("out");
  settings.out = settings.resuming ? std::filesystem::path(cli.resume) : out / (settings.env + "-sac");
  settings.snapshot_dir = settings.out / "snapshots";

  const std::int64_t resume_step = settings.resuming ? sac_program::checkpoint_step(cli, settings.out) : -1;
  std::filesystem::create_directories(settings.out);
  CommandLine saved = cli;
  saved.values["out"] = out.string();
  saved.save(settings.out / "arguments.txt");
  auto dataset_path = [&](const std::string& name) { return out / (settings.env + "_" + name + "-gcrl.hdf5"); };
  if (!settings.resuming)  // a fresh run replaces what an earlier one wrote
    for (const char* name : {"expert", "medium", "medium-replay"}) std::filesystem::remove(dataset_path(name));

  // 1. The expert.
  sac_program::ResumableEpisode<Env> env;
  gcrl::Rng rng(settings.seed);
  Agent expert(config, rng);
  sac_program::Recorder<Env, Agent> recorder(settings, env, expert, resume_step);
  std::fprintf(stderr, "make_dataset: %s, seed %llu: SAC for %lld steps%s -> %s (resume with --resume %s)\n",
               env.name(), static_cast<unsigned long long>(settings.seed), static_cast<long long>(config.total_steps),
               settings.resuming ? (", resuming at step " + std::to_string(resume_step)).c_str() : "", out.c_str(),
               settings.out.c_str());
  const auto outcome = sac_program::train(settings, env, expert, recorder, rng, resume_step);
  sac_program::save_agent_weights(settings.out / "agent.safetensors", expert);
  std::fprintf(stderr, "make_dataset: expert trained: evaluation return %.1f after %lld steps (%.0f updates/s, %.0f env steps/s)\n",
               outcome.final_evaluation.mean_return, static_cast<long long>(outcome.result.steps),
               outcome.result.updates_per_second, outcome.env_steps_per_second);

  // 2. gcrl's reference returns.
  Env reference_env;
  gcrl::Rng random_rng = phase_rng(settings.seed, 1);
  const auto random = sac::evaluate_random(reference_env, reference_episodes, Env::max_episode_steps, random_rng);
  gcrl::Rng expert_rng = phase_rng(settings.seed, 2);
  const auto expert_result = sac::evaluate(reference_env, expert, reference_episodes, Env::max_episode_steps, expert_rng);
  const data::ReferenceScores gcrl_reference{random.mean_return, expert_result.mean_return};
  std::fprintf(stderr, "make_dataset: reference returns over %d episodes: random %.1f, expert %.1f\n",
               reference_episodes, random.mean_return, expert_result.mean_return);

  // 3. The medium snapshot.
  const double target = expert_result.mean_return / 3.0;
  const sac_program::EvaluationRecord* medium = nullptr;
  for (const auto& e : recorder.evaluations())
    if (e.step > config.warmup_steps && (!medium || std::abs(e.mean_return - target) < std::abs(medium->mean_return - target)))
      medium = &e;
  if (!medium) throw gcrl::Error("no evaluation after the first update to pick the medium policy from");
  Agent medium_agent(config, rng);
  sac_program::load_actor_weights(sac_program::snapshot_path(settings.snapshot_dir, medium->step), medium_agent);
  gcrl::Rng medium_rng = phase_rng(settings.seed, 3);
  const auto medium_result =
      sac::evaluate(reference_env, medium_agent, reference_episodes, Env::max_episode_steps, medium_rng);
  std::fprintf(stderr, "make_dataset: medium = the snapshot at step %lld (evaluation return %.1f; target %.1f; "
               "%.1f over %d episodes)\n", static_cast<long long>(medium->step), medium->mean_return, target,
               medium_result.mean_return, reference_episodes);

  // 4. The datasets.
  std::vector<DatasetSummary> summaries;
  auto write = [&](const std::string& name, std::int64_t policy_step, auto&& make) {
    const auto path = dataset_path(name);
    DatasetSummary summary;
    if (std::filesystem::exists(path)) {
      summary = summarize(data::read_d4rl_hdf5<float>(path));
      summary.skipped = true;
    } else {
      const auto dataset = make();
      data::D4rlMetadata metadata{{"algorithm", std::string("SAC")},
                                  {"generator", std::string("gcrl make_dataset")},
                                  {"env", settings.env},
                                  {"dataset", name},
                                  {"policy_step", policy_step},
                                  {"train_steps", config.total_steps},
                                  {"seed", static_cast<std::int64_t>(settings.seed)}};
      data::write_d4rl_hdf5(path, dataset, metadata);
      summary = summarize(dataset);
    }
    summary.name = name;
    summary.file = path.filename().string();
    summary.step = policy_step;
    std::fprintf(stderr, "make_dataset: %s%s: %lld rows, %lld complete episodes, mean return %.1f\n",
                 summary.file.c_str(), summary.skipped ? " (already written)" : "", static_cast<long long>(summary.rows),
                 static_cast<long long>(summary.episodes), summary.mean_return);
    summaries.push_back(summary);
  };
  write("expert", outcome.result.steps, [&] {
    gcrl::Rng r = phase_rng(settings.seed, 4);
    PhaseProgress progress(settings.quiet, "expert rollouts", transitions);
    return rollouts<Env>(expert, transitions, r, progress);
  });
  write("medium", medium->step, [&] {
    gcrl::Rng r = phase_rng(settings.seed, 5);
    PhaseProgress progress(settings.quiet, "medium rollouts", transitions);
    return rollouts<Env>(medium_agent, transitions, r, progress);
  });
  write("medium-replay", medium->step, [&] {
    Agent scratch(config, rng);
    sac::Run<sac_program::ResumableEpisode<Env>, Agent> run(scratch, config, rng);
    run.load(sac_program::checkpoint_path(settings.out));
    return replay_transitions(run.buffer(), medium->step, recorder.episode_ends(), Env::obs_dim, Env::action_dim);
  });

  // 5. The reference scores and the summary.
  const auto json_path = out / (settings.env + "_reference-gcrl.json");
  {
    std::ostringstream json;
    json << "{\n  \"env\": \"" << settings.env << "\",\n  \"seed\": " << settings.seed
         << ",\n  \"train_steps\": " << outcome.result.steps << ",\n  \"reference_episodes\": " << reference_episodes
         << ",\n  \"random_return\": " << json_number(random.mean_return)
         << ",\n  \"random_return_std\": " << json_number(random.std_return)
         << ",\n  \"expert_return\": " << json_number(expert_result.mean_return)
         << ",\n  \"expert_return_std\": " << json_number(expert_result.std_return)
         << ",\n  \"expert_final_eval_return\": " << json_number(outcome.final_evaluation.mean_return)
         << ",\n  \"medium_target_return\": " << json_number(target) << ",\n  \"medium_step\": " << medium->step
         << ",\n  \"medium_eval_return\": " << json_number(medium->mean_return)
         << ",\n  \"medium_return\": " << json_number(medium_result.mean_return)
         << ",\n  \"medium_return_std\": " << json_number(medium_result.std_return)
         << ",\n  \"d4rl_random_return\": " << json_number(settings.reference.random)
         << ",\n  \"d4rl_expert_return\": " << json_number(settings.reference.expert)
         << ",\n  \"updates_per_second\": " << json_number(outcome.result.updates_per_second)
         << ",\n  \"env_steps_per_second\": " << json_number(outcome.env_steps_per_second)
         << ",\n  \"datasets\": {";
    for (std::size_t i = 0; i < summaries.size(); ++i) {
      const auto& s = summaries[i];
      json << (i ? "," : "") << "\n    \"" << s.name << "\": {\"file\": \"" << s.file << "\", \"rows\": " << s.rows
           << ", \"policy_step\": " << s.step << ", \"complete_episodes\": " << s.episodes
           << ", \"mean_return\": " << json_number(s.mean_return) << ", \"normalized_score\": "
           << json_number(s.episodes > 0 ? data::normalized_score(s.mean_return, gcrl_reference) : std::nan(""))
           << "}";
    }
    json << "\n  }\n}\n";
    gcrl::replace_file_with_text(json_path, json.str());
  }
  std::printf("random %.1f, expert %.1f, medium (step %lld) %.1f; datasets in %s\n", random.mean_return,
              expert_result.mean_return, static_cast<long long>(medium->step), medium_result.mean_return, out.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CommandLine cli("make_dataset", usage,
          {{"env", "hopper"},
           {"out", "datasets"},
           {"train-steps", "1000000"},
           {"transitions", "1000000"},
           {"seed", "0"},
           {"eval-every", "5000"},
           {"eval-episodes", "10"},
           {"warmup", "10000"},
           {"save-every", "0"},
           {"reference-episodes", "100"},
           {"threads", "1"},
           {"inspect", ""}},
          {"threads", "save-every"});
  cli.parse_command_line(argc, argv);
  try {
    if (!cli.text("inspect").empty()) return inspect(cli.text("inspect"));
    if (!cli.resume.empty()) {  // RUN is OUT/ENV-sac: the datasets go next to it
      auto run_folder = std::filesystem::path(cli.resume).lexically_normal();
      if (!run_folder.has_filename()) run_folder = run_folder.parent_path();  // "RUN/"
      const auto parent = run_folder.parent_path();
      cli.values["out"] = parent.empty() ? "." : parent.string();
    }
    return sac_program::with_environment(cli, [&]<class Env>() { return run<Env>(cli); });
  } catch (const gcrl::Error& error) {
    std::fprintf(stderr, "\nmake_dataset: %s\n", error.what());
    return 1;
  }
}
