// sac: train SAC (algo/sac.hpp, nn::SacAgent with 256-unit networks and the usual defaults) on
// one of the MuJoCo locomotion ports.
//
//   sac --env hopper --steps 1000000 --seed 0 --out runs/sac-hopper-0
//   sac --resume runs/sac-hopper-0          (continues an interrupted run, bit for bit)
//
// Writes OUT/curve.csv (one row per evaluation, columns in sac_program.hpp's Recorder),
// OUT/summary.json, OUT/agent.safetensors (the final networks: actor.*, critic.*, target.*,
// log_alpha), OUT/checkpoint.safetensors with OUT/checkpoint-state-STEP.safetensors (the run,
// at every --save-every steps) and OUT/arguments.txt (the settings, so --resume needs nothing
// else). The D4RL score normalises with D4RL's reference returns, which were measured on
// D4RL's own MuJoCo 2.0 environments: on these ports it is indicative, not comparable.
#include <cstdio>
#include <filesystem>
#include <string>

#include "gcrl/core/retained_heap.hpp"
#include "sac_program.hpp"

namespace {

using examples::CommandLine;

const char* const usage = R"(usage: sac [options]
  --env NAME          hopper | halfcheetah | walker2d                (default hopper)
  --steps N           environment steps                              (default 1000000)
  --seed S            random seed                                    (default 0)
  --out DIR           output folder                                  (default runs/sac-ENV-SEED)
  --eval-every N      steps between evaluations                      (default 5000)
  --eval-episodes N   deterministic episodes per evaluation          (default 10)
  --warmup N          uniform random actions, no updates, before N   (default 10000)
  --save-every N      steps between checkpoints, a multiple of
                      --eval-every; 0: at every evaluation           (default 0)
  --threads N         threads for the matrix products                (default 1)
  --resume DIR        continue the run saved in DIR (its settings; --steps may extend it)
  --quiet             no progress line
  --help              this text
)";

void write_summary(const std::filesystem::path& path, const CommandLine& cli, const sac_program::Settings& settings,
                   const sac_program::TrainingOutcome& outcome, const std::vector<sac_program::EvaluationRecord>& evaluations,
                   int hidden) {
  sac_program::EvaluationRecord best = evaluations.front();
  for (const auto& e : evaluations)
    if (e.mean_return > best.mean_return) best = e;
  const auto& final_evaluation = outcome.final_evaluation;
  char buffer[2048];
  std::snprintf(buffer, sizeof buffer,
                "{\n  \"env\": \"%s\",\n  \"seed\": %llu,\n  \"steps\": %lld,\n  \"episodes\": %lld,\n"
                "  \"gradient_steps\": %lld,\n  \"final_eval_return\": %.6f,\n  \"final_eval_return_std\": %.6f,\n"
                "  \"final_eval_length\": %.2f,\n  \"final_d4rl_score\": %.4f,\n  \"best_eval_return\": %.6f,\n"
                "  \"best_eval_step\": %lld,\n  \"warmup\": %lld,\n  \"eval_every\": %lld,\n  \"eval_episodes\": %d,\n"
                "  \"hidden\": %d,\n  \"batch_size\": %d,\n  \"threads\": %s,\n"
                "  \"wall_seconds\": %.3f,\n  \"updates_per_second\": %.1f,\n  \"env_steps_per_second\": %.1f,\n"
                "  \"resumed\": %s,\n  \"peak_rss_mb\": %.1f\n}\n",
                settings.env.c_str(), static_cast<unsigned long long>(settings.seed),
                static_cast<long long>(outcome.result.steps), static_cast<long long>(outcome.result.episodes),
                static_cast<long long>(outcome.result.gradient_steps), final_evaluation.mean_return,
                final_evaluation.std_return, final_evaluation.mean_length,
                gcrl::data::normalized_score(final_evaluation.mean_return, settings.reference), best.mean_return,
                static_cast<long long>(best.step), static_cast<long long>(settings.config.warmup_steps),
                static_cast<long long>(settings.config.eval_every), settings.config.eval_episodes, hidden,
                settings.config.batch_size, cli.text("threads").c_str(), outcome.result.wall_seconds,
                outcome.result.updates_per_second, outcome.env_steps_per_second,
                settings.resuming ? "true" : "false", examples::peak_rss_mb());
  gcrl::replace_file_with_text(path, buffer);
}

template <class Env>
int run(const CommandLine& cli) {
  using Agent = gcrl::sac::AgentOf<Env>;
  sac_program::Settings settings = sac_program::read_settings(cli, "steps");
  auto& config = settings.config;
  settings.out = cli.text("out").empty() ? "runs/sac-" + settings.env + "-" + cli.text("seed") : cli.text("out");

  const std::int64_t resume_step = settings.resuming ? sac_program::checkpoint_step(cli, settings.out) : -1;
  if (settings.resuming && config.total_steps < resume_step)
    cli.fail("--steps " + std::to_string(config.total_steps) + " is before the checkpoint's step " +
             std::to_string(resume_step));
  std::filesystem::create_directories(settings.out);
  CommandLine saved = cli;
  saved.values["out"] = settings.out.string();
  saved.save(settings.out / "arguments.txt");

  sac_program::ResumableEpisode<Env> env;
  gcrl::Rng rng(settings.seed);
  Agent agent(config, rng);
  sac_program::Recorder<Env, Agent> recorder(settings, env, agent, resume_step);
  std::fprintf(stderr, "sac: %s, seed %llu, %lld steps (warm-up %lld, evaluation every %lld)%s -> %s\n", env.name(),
               static_cast<unsigned long long>(settings.seed), static_cast<long long>(config.total_steps),
               static_cast<long long>(config.warmup_steps), static_cast<long long>(config.eval_every),
               settings.resuming ? (", resuming at step " + std::to_string(resume_step)).c_str() : "",
               settings.out.c_str());

  const auto outcome = sac_program::train(settings, env, agent, recorder, rng, resume_step);
  sac_program::save_agent_weights(settings.out / "agent.safetensors", agent);
  write_summary(settings.out / "summary.json", cli, settings, outcome, recorder.evaluations(), Agent::actor_hidden);
  std::printf("final evaluation return %.1f ± %.1f (D4RL score %.1f), %lld steps in %.1f s "
              "(%.0f updates/s, %.0f env steps/s)\n",
              outcome.final_evaluation.mean_return, outcome.final_evaluation.std_return,
              gcrl::data::normalized_score(outcome.final_evaluation.mean_return, settings.reference),
              static_cast<long long>(outcome.result.steps), outcome.result.wall_seconds,
              outcome.result.updates_per_second, outcome.env_steps_per_second);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  gcrl::retain_freed_memory();  // core/retained_heap.hpp
  CommandLine cli{"sac",
          usage,
          {{"env", "hopper"},
           {"steps", "1000000"},
           {"seed", "0"},
           {"out", ""},
           {"eval-every", "5000"},
           {"eval-episodes", "10"},
           {"warmup", "10000"},
           {"save-every", "0"},
           {"threads", "1"}},
          {"steps", "save-every", "threads"}};
  cli.parse_command_line(argc, argv);
  try {
    return sac_program::with_environment(cli, [&]<class Env>() { return run<Env>(cli); });
  } catch (const gcrl::Error& error) {
    std::fprintf(stderr, "\nsac: %s\n", error.what());
    return 1;
  }
}
