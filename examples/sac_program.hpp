// The parts the sac and make_dataset programs share: the locomotion
// environment with a resumable episode, and the observer of a SAC training run (progress,
// curve.csv, checkpoints, snapshots of the actor).
//
// Exact resume. sac::Run checkpoints everything of a run but the environment, and a resumed
// run starts a fresh episode (algo/sac.hpp): it continues bit for bit only when it was saved
// at an episode end, and evaluations, where the checkpoints are written, rarely fall on one
// (Hopper and Walker2d end their episodes whenever they fall). So the programs train on
// ResumableEpisode<Env>, which saves the episode in progress next to the run's checkpoint
// (MuJoCo's time, qpos, qvel, activations and the constraint solver's warm start, which
// mj_copyData would carry and set_state would not, plus its step count and return) and, at the
// first reset() of the resumed run, puts it back instead of starting an episode, drawing
// nothing from the run's random stream. The resumed run is then the uninterrupted one, bit for
// bit: tests/examples/test_sac_cli.sh kills a run, resumes it and compares the bytes.
//
// Files of a run in OUT: arguments.txt (the settings, for --resume), curve.csv (one row per
// evaluation), checkpoint.safetensors (sac::Run: agent, optimizers, replay buffer, random
// streams, counters) and checkpoint-state-STEP.safetensors (the episode in progress and the
// program's own records: the evaluations and the training episodes' ends), both written at
// the same evaluation; the state file is written first and named by its step, so a kill
// between the two writes leaves the previous pair intact.
#pragma once

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "command_line.hpp"
#include "gcrl/algo/csv_file.hpp"
#include "gcrl/algo/status_line.hpp"
#include "gcrl/data/normalized_score.hpp"
#include "gcrl/env/half_cheetah.hpp"
#include "gcrl/env/hopper.hpp"
#include "gcrl/env/walker2d.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/sac.hpp"

namespace sac_program {

namespace sac = gcrl::algo::sac;

using examples::CommandLine;

// ---- the environments --------------------------------------------------------------------

inline const char* const environment_names = "hopper | halfcheetah | walker2d";

// The one place where a runtime name picks a compile-time type: f.template operator()<Env>().
template <class F>
int with_environment(const CommandLine& cli, F&& f) {
  const std::string& env = cli.text("env");
  if (env == "hopper") return f.template operator()<gcrl::env::Hopper>();
  if (env == "halfcheetah") return f.template operator()<gcrl::env::HalfCheetah>();
  if (env == "walker2d") return f.template operator()<gcrl::env::Walker2d>();
  cli.fail("unknown environment '" + env + "' (" + environment_names + ")");
}

// Env, whose episode in progress can be saved with a checkpoint and restored by the first
// reset() after a resume (see the top of this file). Its own step counter decides `truncated`
// (Env's limit, max_episode_steps), because a restored episode's Env counter restarts at 0.
// A copy is a fresh environment for evaluations: it does not inherit a pending restore.
template <class Env>
class ResumableEpisode {
 public:
  static constexpr int obs_dim = Env::obs_dim;
  static constexpr int action_dim = Env::action_dim;
  static constexpr double action_low = Env::action_low;
  static constexpr double action_high = Env::action_high;
  static constexpr int max_episode_steps = Env::max_episode_steps;
  using Observation = typename Env::Observation;
  using Action = typename Env::Action;

  ResumableEpisode() = default;
  ResumableEpisode(const ResumableEpisode& other)
      : env_(other.env_), open_(other.open_), elapsed_(other.elapsed_), return_(other.return_),
        last_terminated_(other.last_terminated_), last_truncated_(other.last_truncated_) {}
  ResumableEpisode& operator=(const ResumableEpisode&) = delete;

  const char* name() const { return env_.name(); }
  Env& env() { return env_; }

  Observation reset(gcrl::Rng& rng) {
    if (pending_) {
      restore(*pending_);
      pending_.reset();
      return env_.observation();
    }
    open_ = true;
    elapsed_ = 0;
    return_ = 0.0;
    return env_.reset(rng);
  }

  gcrl::env::StepResult<Observation> step(const Action& action) {
    auto result = env_.step(action);
    ++elapsed_;
    return_ += result.reward;
    result.truncated = elapsed_ >= max_episode_steps;
    if (result.terminated || result.truncated) {
      open_ = false;
      last_terminated_ = result.terminated;
      last_truncated_ = result.truncated;
    }
    return result;
  }

  // Of the episode in progress, or of the one that just ended.
  double episode_return() const { return return_; }
  int episode_length() const { return elapsed_; }
  bool last_terminated() const { return last_terminated_; }
  bool last_truncated() const { return last_truncated_; }

  void write(gcrl::SafetensorsWriter& writer) const {
    const mjModel* m = env_.model();
    const mjData* d = env_.data();
    writer.add("episode.open", {1}, std::vector<std::uint8_t>{std::uint8_t(open_)});
    writer.add("episode.elapsed", {1}, std::vector<std::int64_t>{elapsed_});
    writer.add("episode.return", {1}, std::vector<double>{return_});
    writer.add("episode.time", {1}, std::vector<double>{d->time});
    writer.add("episode.qpos", {m->nq}, std::span<const double>(d->qpos, std::size_t(m->nq)));
    writer.add("episode.qvel", {m->nv}, std::span<const double>(d->qvel, std::size_t(m->nv)));
    writer.add("episode.act", {m->na}, std::span<const double>(d->act, std::size_t(m->na)));
    writer.add("episode.qacc_warmstart", {m->nv}, std::span<const double>(d->qacc_warmstart, std::size_t(m->nv)));
  }

  // Reads what write() wrote; the episode comes back at the next reset() if it was in progress.
  void read(gcrl::SafetensorsFile& file) {
    const mjModel* m = env_.model();
    Saved saved;
    saved.open = file.read_vector<std::uint8_t>("episode.open").at(0) != 0;
    saved.elapsed = file.read_vector<std::int64_t>("episode.elapsed").at(0);
    saved.episode_return = file.read_vector<double>("episode.return").at(0);
    saved.time = file.read_vector<double>("episode.time").at(0);
    auto read_state = [&](const char* name, int size, std::vector<double>& out) {
      out.resize(std::size_t(size));
      file.read(name, {size}, std::span<double>(out));
    };
    read_state("episode.qpos", m->nq, saved.qpos);
    read_state("episode.qvel", m->nv, saved.qvel);
    read_state("episode.act", m->na, saved.act);
    read_state("episode.qacc_warmstart", m->nv, saved.qacc_warmstart);
    if (saved.open) pending_ = std::move(saved);
  }

 private:
  struct Saved {
    bool open = false;
    std::int64_t elapsed = 0;
    double episode_return = 0.0, time = 0.0;
    std::vector<double> qpos, qvel, act, qacc_warmstart;
  };

  void restore(const Saved& saved) {
    gcrl::Rng unused(0);
    env_.reset(unused);  // zeroes everything else of mjData; the run's stream is not touched
    const mjModel* m = env_.model();
    mjData* d = env_.data();
    d->time = saved.time;
    std::memcpy(d->qpos, saved.qpos.data(), sizeof(double) * std::size_t(m->nq));
    std::memcpy(d->qvel, saved.qvel.data(), sizeof(double) * std::size_t(m->nv));
    std::memcpy(d->act, saved.act.data(), sizeof(double) * std::size_t(m->na));
    mj_forward(m, d);
    // After mj_forward, which overwrites the warm start with the accelerations it computed.
    std::memcpy(d->qacc_warmstart, saved.qacc_warmstart.data(), sizeof(double) * std::size_t(m->nv));
    open_ = true;
    elapsed_ = saved.elapsed;
    return_ = saved.episode_return;
  }

  Env env_;
  bool open_ = false;
  std::int64_t elapsed_ = 0;
  double return_ = 0.0;
  bool last_terminated_ = false, last_truncated_ = false;
  std::optional<Saved> pending_;
};

// ---- weights -----------------------------------------------------------------------------

// The networks without the optimizers: actor.*, critic.*, target.*, log_alpha.
template <class Agent>
void save_agent_weights(const std::filesystem::path& path, const Agent& agent) {
  gcrl::SafetensorsWriter writer;
  writer.add_metadata("format", "gcrl.sac.agent");
  gcrl::nn::write_parameters(writer, agent.actor_parameters(), "actor.");
  gcrl::nn::write_parameters(writer, agent.critic_parameters(), "critic.");
  gcrl::nn::write_parameters(writer, agent.target_parameters(), "target.");
  gcrl::nn::write_parameters(writer, agent.alpha_parameters());
  writer.save(path);
}

// The actor alone (actor.trunk.0.weight, ...): what acting needs.
template <class Agent>
void save_actor_weights(const std::filesystem::path& path, const Agent& agent) {
  gcrl::SafetensorsWriter writer;
  writer.add_metadata("format", "gcrl.sac.actor");
  gcrl::nn::write_parameters(writer, agent.actor_parameters(), "actor.");
  writer.save(path);
}

template <class Agent>
void load_actor_weights(const std::filesystem::path& path, Agent& agent) {
  auto file = gcrl::SafetensorsFile::load(path);
  auto staged = gcrl::nn::stage_parameters(file, agent.actor_parameters(), "actor.");
  file.require_all_consumed();
  gcrl::nn::commit_parameters(agent.actor_parameters(), staged);
}

// ---- the training run --------------------------------------------------------------------

struct Settings {
  std::string env;
  std::uint64_t seed = 0;
  std::filesystem::path out;
  std::int64_t save_every = 0;               // environment steps between checkpoints (a multiple of eval_every)
  std::filesystem::path snapshot_dir;        // empty: no actor snapshots at the evaluations
  bool quiet = false;
  bool resuming = false;
  sac::SacConfig config;
  gcrl::data::ReferenceScores reference;  // D4RL's, for the curve's d4rl_score
};

// The settings both programs read the same way. `steps_flag` names the flag holding the number
// of training steps ("steps" for sac, "train-steps" for make_dataset). Also sets the matrix
// products' thread count.
inline Settings read_settings(const CommandLine& cli, const char* steps_flag) {
  Settings settings;
  settings.env = cli.text("env");
  settings.seed = static_cast<std::uint64_t>(cli.integer("seed", 0));
  settings.quiet = cli.quiet;
  settings.resuming = !cli.resume.empty();
  settings.reference = gcrl::data::d4rl_reference_scores(settings.env);
  auto& config = settings.config;
  config.total_steps = cli.integer(steps_flag, 1);
  config.eval_every = cli.integer("eval-every", 1);
  config.eval_episodes = static_cast<int>(cli.integer("eval-episodes", 1));
  config.warmup_steps = cli.integer("warmup", 0);
  settings.save_every = cli.integer("save-every", 0);
  if (settings.save_every == 0) settings.save_every = config.eval_every;
  if (settings.save_every % config.eval_every != 0)
    cli.fail("--save-every must be a multiple of --eval-every (" + std::to_string(config.eval_every) + "), got " +
             std::to_string(settings.save_every));
  gcrl::nn::set_num_threads(static_cast<int>(cli.integer("threads", 1)));
  return settings;
}

struct EvaluationRecord {
  std::int64_t step = 0;
  double mean_return = 0.0, std_return = 0.0, mean_length = 0.0;
};

// Training episodes' ends, in order: the step of the last transition and how it ended.
struct EpisodeEnds {
  std::vector<std::int64_t> steps;
  std::vector<std::uint8_t> flags;  // bit 0: terminated, bit 1: truncated
};

inline std::filesystem::path checkpoint_path(const std::filesystem::path& out) { return out / "checkpoint.safetensors"; }
inline std::filesystem::path state_path(const std::filesystem::path& out, std::int64_t step) {
  return out / ("checkpoint-state-" + std::to_string(step) + ".safetensors");
}
inline std::filesystem::path snapshot_path(const std::filesystem::path& dir, std::int64_t step) {
  return dir / ("actor-" + std::to_string(step) + ".safetensors");
}

// The step of the checkpoint in OUT (refusing to resume without one).
inline std::int64_t checkpoint_step(const CommandLine& cli, const std::filesystem::path& out) {
  const auto path = checkpoint_path(out);
  if (!std::filesystem::exists(path)) cli.fail("cannot resume: no checkpoint at '" + path.string() + "'");
  auto file = gcrl::SafetensorsFile::load(path);
  const std::int64_t step = file.read_vector<std::int64_t>("counters").at(0);
  if (!std::filesystem::exists(state_path(out, step)))
    cli.fail("cannot resume: '" + state_path(out, step).string() + "' is missing");
  return step;
}

// Observes sac::train: draws the progress line, writes curve.csv, the checkpoints and the
// actor snapshots, and keeps the evaluations and the training episodes' ends.
//
// curve.csv: step,eval_return,eval_return_std,eval_length,d4rl_score,episode_return,episodes,
//            gradient_steps,critic_loss,actor_loss,alpha,wall_seconds
// eval_*: the deterministic policy's mean over --eval-episodes episodes (std: over them);
// d4rl_score: eval_return normalised with D4RL's reference returns; episode_return: the mean
// return of the training episodes that ended since the previous evaluation (empty if none);
// episodes: training episodes so far; the losses and α: of the latest update.
template <class Env, class Agent>
class Recorder {
 public:
  static constexpr const char* header =
      "step,eval_return,eval_return_std,eval_length,d4rl_score,episode_return,episodes,gradient_steps,critic_loss,"
      "actor_loss,alpha,wall_seconds";

  Recorder(const Settings& settings, ResumableEpisode<Env>& env, const Agent& agent, std::int64_t resume_step)
      : settings_(settings), env_(env), agent_(agent), curve_(settings.out / "curve.csv", header, resume_step) {
    if (resume_step >= 0) read_state(resume_step);
    if (!settings.snapshot_dir.empty()) std::filesystem::create_directories(settings.snapshot_dir);
  }
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  const std::vector<EvaluationRecord>& evaluations() const { return evaluations_; }
  const EpisodeEnds& episode_ends() const { return ends_; }

  void on_episode(const sac::EpisodeEvent& event) {
    // The environment's return, not the event's: the loop restarts its count when a run resumes.
    returns_since_evaluation_ += env_.episode_return();
    ++episodes_since_evaluation_;
    ends_.steps.push_back(event.step);
    ends_.flags.push_back(std::uint8_t((env_.last_terminated() ? 1 : 0) | (env_.last_truncated() ? 2 : 0)));
  }

  void on_progress(const gcrl::algo::ProgressEvent& event) {
    if (settings_.quiet || !line_.due(event.step >= event.total_steps)) return;
    const auto text = gcrl::algo::progress_text(event);
    char evaluation[64] = "-";
    if (!evaluations_.empty())
      std::snprintf(evaluation, sizeof evaluation, "%.1f (D4RL score %.1f)", evaluations_.back().mean_return,
                    gcrl::data::normalized_score(evaluations_.back().mean_return, settings_.reference));
    line_.draw("[%s] %5.1f%% %9lld/%lld steps %6.0f steps/s ETA %s  eval %s  critic loss %.3f", text.bar,
               text.percent, static_cast<long long>(event.step), static_cast<long long>(event.total_steps),
               text.steps_per_second, text.time_left, evaluation, event.loss);
  }

  template <class Run>
  void on_evaluation(const sac::EvaluationEvent& event, const Run& run) {
    const auto& result = event.result;
    evaluations_.push_back({event.step, result.mean_return, result.std_return, result.mean_length});
    char episode_return[32] = "";
    if (episodes_since_evaluation_ > 0)
      std::snprintf(episode_return, sizeof episode_return, "%.6f",
                    returns_since_evaluation_ / double(episodes_since_evaluation_));
    curve_.row("%lld,%.6f,%.6f,%.2f,%.4f,%s,%lld,%lld,%.6f,%.6f,%.6f,%.3f", static_cast<long long>(event.step),
               result.mean_return, result.std_return, result.mean_length,
               gcrl::data::normalized_score(result.mean_return, settings_.reference), episode_return,
               static_cast<long long>(run.episodes), static_cast<long long>(event.gradient_steps),
               event.last_update.critic_loss, event.last_update.actor_loss, event.last_update.alpha,
               event.wall_seconds);
    returns_since_evaluation_ = 0.0;
    episodes_since_evaluation_ = 0;
    if (!settings_.snapshot_dir.empty())
      save_actor_weights(snapshot_path(settings_.snapshot_dir, event.step), agent_);
    if (event.step % settings_.save_every == 0 || event.step >= settings_.config.total_steps) save(event.step, run);
  }

  void finish() { line_.finish(); }

 private:
  template <class Run>
  void save(std::int64_t step, const Run& run) {
    gcrl::SafetensorsWriter writer;
    writer.add_metadata("format", "gcrl.sac-program.state");
    writer.add_metadata("step", std::to_string(step));
    env_.write(writer);
    const auto n = static_cast<std::int64_t>(evaluations_.size());
    std::vector<double> table;
    for (const auto& e : evaluations_)
      table.insert(table.end(), {double(e.step), e.mean_return, e.std_return, e.mean_length});
    writer.add("evaluations", {n, 4}, table);
    writer.add("episode_ends.steps", {std::int64_t(ends_.steps.size())}, ends_.steps);
    writer.add("episode_ends.flags", {std::int64_t(ends_.flags.size())}, ends_.flags);
    writer.save(state_path(settings_.out, step));
    run.save(checkpoint_path(settings_.out));
    // The pair is complete: earlier states are no longer needed.
    for (const auto& entry : std::filesystem::directory_iterator(settings_.out)) {
      const auto name = entry.path().filename().string();
      if (name.rfind("checkpoint-state-", 0) == 0 && entry.path() != state_path(settings_.out, step))
        std::filesystem::remove(entry.path());
    }
  }

  void read_state(std::int64_t step) {
    auto file = gcrl::SafetensorsFile::load(state_path(settings_.out, step));
    if (!file.metadata().count("format") || file.metadata("format") != "gcrl.sac-program.state")
      throw gcrl::Error(file.path() + ": not a checkpoint state of the sac programs");
    env_.read(file);
    const auto table = file.read_vector<double>("evaluations");
    for (std::size_t i = 0; i + 3 < table.size(); i += 4)
      evaluations_.push_back({std::int64_t(table[i]), table[i + 1], table[i + 2], table[i + 3]});
    ends_.steps = file.read_vector<std::int64_t>("episode_ends.steps");
    ends_.flags = file.read_vector<std::uint8_t>("episode_ends.flags");
    if (ends_.steps.size() != ends_.flags.size()) throw gcrl::Error(file.path() + ": malformed episode_ends");
    file.require_all_consumed();
  }

  const Settings& settings_;
  ResumableEpisode<Env>& env_;
  const Agent& agent_;
  gcrl::algo::CsvFile curve_;
  std::vector<EvaluationRecord> evaluations_;
  EpisodeEnds ends_;
  double returns_since_evaluation_ = 0.0;
  std::int64_t episodes_since_evaluation_ = 0;
  gcrl::algo::StatusLine line_;
};

struct TrainingOutcome {
  sac::Result result;
  EvaluationRecord final_evaluation;
  std::int64_t session_start_step = 0;
  double session_seconds = 0.0;
  double env_steps_per_second = 0.0;  // of this session, evaluations and checkpoints included
};

// Trains the agent (or continues the run saved in settings.out) and leaves `recorder` holding
// the run's evaluations. A run resumed after its last step only reloads the agent.
template <class Env, class Agent>
TrainingOutcome train(const Settings& settings, ResumableEpisode<Env>& env, Agent& agent, Recorder<Env, Agent>& recorder,
                      gcrl::Rng& rng, std::int64_t resume_step) {
  TrainingOutcome outcome;
  outcome.session_start_step = std::max<std::int64_t>(resume_step, 0);
  const auto start = std::chrono::steady_clock::now();
  if (resume_step >= settings.config.total_steps) {
    sac::Run<ResumableEpisode<Env>, Agent> run(agent, settings.config, rng);
    run.load(checkpoint_path(settings.out));
    outcome.result.steps = run.step;
    outcome.result.episodes = run.episodes;
    outcome.result.gradient_steps = run.gradient_steps;
    outcome.result.wall_seconds = run.clock.seconds_before;
  } else {
    outcome.result = sac::train(env, agent, settings.config, rng, recorder,
                                settings.resuming ? checkpoint_path(settings.out) : std::filesystem::path{});
  }
  recorder.finish();
  outcome.session_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  outcome.env_steps_per_second =
      outcome.session_seconds > 0 ? double(outcome.result.steps - outcome.session_start_step) / outcome.session_seconds
                                  : 0.0;
  if (recorder.evaluations().empty()) throw gcrl::Error("the run recorded no evaluation");
  outcome.final_evaluation = recorder.evaluations().back();
  return outcome;
}

}  // namespace sac_program
