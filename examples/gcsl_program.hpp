// The gcsl program's parts shared by its translation units: options, the training run of one
// (environment, policy) pair, and the policy names. Each environment's policies are compiled
// in their own file (gcsl_<env>.cpp), so the 38 policy types per environment build in parallel.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "command_line.hpp"
#include "gcrl/gcsl.hpp"

namespace gcsl_program {


inline const char* const usage = R"(usage: gcsl [options]
  --env NAME           pointmass-empty | pointmass-rooms | lunar | pusher | door
                                                                   (default pointmass-empty)
  --policy NAME        mlp | full-s | full-l | constrained | base | concat | film | gated,
                       each optionally with +tgt (an EMA target network acts) and, for the
                       transformers, +vr (VICReg), e.g. gated+tgt+vr   (default mlp);
                       full-s-goal-last, full-l-goal-last: full decoding with the goal token
                       after the action queries, as in the reference code (no query sees it)
  --steps N            environment steps                           (default 200000)
  --seed S             random seed                                 (default 0)
  --out DIR            output folder                               (default runs/ENV-POLICY-SEED)
  --eval-every N       steps between evaluations                   (default 2000)
  --eval-episodes N    greedy episodes per evaluation              (default 50)
  --collection MODE    greedy | sample, after the random phase     (default greedy)
  --threads N          threads for the matrix products             (default 1)
  --resume DIR         continue the run saved in DIR (its settings; --steps may extend
                       it, --threads may change)
  --evaluate DIR       evaluate the acting network of DIR's latest checkpoint on fresh
                       episodes and print the result (--eval-episodes, --seed may change)
  --quiet              no progress bar
  --help               this text
)";

using examples::CommandLine;

inline CommandLine command_line() {
  CommandLine options("gcsl", usage,
                     {{"env", "pointmass-empty"},
                      {"policy", "mlp"},
                      {"steps", "200000"},
                      {"seed", "0"},
                      {"eval-every", "2000"},
                      {"eval-episodes", "50"},
                      {"collection", "greedy"},
                      {"threads", "1"},
                      {"out", ""}},
                     {"steps", "threads"});
  options.evaluate_saved_runs({"eval-episodes", "seed", "threads"});
  return options;
}

[[noreturn]] inline void fail(const std::string& message) {
  std::fprintf(stderr, "gcsl: %s\n\n%s", message.c_str(), usage);
  std::exit(2);
}

inline void write_summary(const std::filesystem::path& path, const gcrl::algo::TrainingSummary& summary,
                   const CommandLine& options, bool resumed) {
  char buffer[1024];
  std::snprintf(buffer, sizeof buffer,
                "{\n  \"env\": \"%s\",\n  \"policy\": \"%s\",\n  \"seed\": %s,\n  \"steps\": %lld,\n"
                "  \"gradient_steps\": %lld,\n  \"final_success_ratio\": %.6f,\n  \"final_distance\": %.6f,\n"
                "  \"wall_seconds\": %.3f,\n  \"train_steps_per_second\": %.1f,\n  \"env_steps_per_second\": %.1f,\n"
                "  \"threads\": %s,\n  \"collection\": \"%s\",\n  \"resumed\": %s,\n  \"peak_rss_mb\": %.1f\n}\n",
                summary.env.c_str(), options.values.at("policy").c_str(), options.values.at("seed").c_str(),
                static_cast<long long>(summary.steps), static_cast<long long>(summary.gradient_steps),
                summary.final_evaluation.success_ratio, summary.final_evaluation.final_distance,
                summary.wall_seconds, summary.train_steps_per_second, summary.env_steps_per_second,
                options.values.at("threads").c_str(), options.values.at("collection").c_str(),
                resumed ? "true" : "false", examples::peak_rss_mb());
  gcrl::replace_file_with_text(path, buffer);
}

// --evaluate DIR: the network that acts (the target with +tgt) at DIR's latest checkpoint,
// on --eval-episodes fresh greedy episodes drawn from --seed; the run itself is untouched.
template <class Env, class Policy>
int evaluate_saved(const CommandLine& options) {
  namespace algo = gcrl::algo;
  const std::filesystem::path folder = options.values.at("out");
  const auto checkpoint_path = folder / "checkpoint.safetensors";
  if (!std::filesystem::exists(checkpoint_path))
    fail("cannot evaluate: no checkpoint at '" + checkpoint_path.string() + "'");
  const auto seed = static_cast<std::uint64_t>(options.integer("seed", 0));
  const int episodes = static_cast<int>(options.integer("eval-episodes", 1));
  gcrl::nn::set_num_threads(static_cast<int>(options.integer("threads", 1)));
  gcrl::Rng rng(seed);
  Policy policy(rng);
  const auto step = algo::gcsl::load_acting_weights(checkpoint_path, policy);
  constexpr bool target_acts = requires { policy.target_parameters(); };

  Env env;
  const auto result = algo::evaluate(env, policy, episodes, algo::gcsl::Config{}.horizon, rng);
  std::printf("%s at step %lld (%s acting), %d episodes: success ratio %.3f, final distance %.4f, action entropy "
              "%.3f nats, top action %d at %.1f%%, goal sensitivity %.3f\n",
              folder.c_str(), static_cast<long long>(step), target_acts ? "target network" : "policy", episodes,
              result.success_ratio, result.final_distance, result.action_entropy, result.top_action,
              100 * result.top_action_share, result.goal_sensitivity);
  if (algo::collapsed(result, Env::num_actions))
    std::printf("warning: collapsed to one near-certain action\n");
  else if (algo::ignores_goal(result, Env::num_actions))
    std::printf("warning: ignores its goal\n");
  return 0;
}

template <class Env, class Policy>
int run(const CommandLine& options) {
  namespace algo = gcrl::algo;
  if (!options.evaluate.empty()) return evaluate_saved<Env, Policy>(options);
  const auto seed = static_cast<std::uint64_t>(options.integer("seed", 0));
  algo::gcsl::Config config;
  config.total_steps = options.integer("steps", 1);
  config.eval_every = options.integer("eval-every", 1);
  config.eval_episodes = static_cast<int>(options.integer("eval-episodes", 1));
  const std::string& collection = options.values.at("collection");
  if (collection != "sample" && collection != "greedy") fail("--collection must be sample or greedy");
  config.collection = collection == "sample" ? gcrl::ActionMode::Sample : gcrl::ActionMode::Greedy;
  gcrl::nn::set_num_threads(static_cast<int>(options.integer("threads", 1)));

  const std::filesystem::path out = options.values.at("out");
  std::filesystem::create_directories(out);
  const bool resuming = !options.resume.empty();
  const auto checkpoint_path = out / "checkpoint.safetensors";
  std::int64_t resume_step = -1;
  if (resuming) {
    if (!std::filesystem::exists(checkpoint_path))
      fail("cannot resume: no checkpoint at '" + checkpoint_path.string() + "'");
    auto file = gcrl::SafetensorsFile::load(checkpoint_path);
    resume_step = file.read_vector<std::int64_t>("counters").at(0);
  }
  options.save(out / "arguments.txt");

  Env env;
  gcrl::Rng rng(seed);
  Policy policy(rng);
  algo::CurveWriter curve(out / "curve.csv", resume_step);
  algo::CheckpointWriter checkpoint(checkpoint_path);
  algo::ProgressBar progress;
  algo::NoObserver silent;
  std::fprintf(stderr, "gcsl: %s, policy %s (%zu parameters), seed %llu, %lld steps%s -> %s\n", env.name(),
               options.values.at("policy").c_str(), policy.parameters().parameter_count(),
               static_cast<unsigned long long>(seed), static_cast<long long>(config.total_steps),
               resuming ? (", resuming at step " + std::to_string(resume_step)).c_str() : "", out.c_str());

  auto train = [&](auto& display) {
    algo::Observers observers(curve, checkpoint, display);
    return algo::gcsl::train(env, policy, config, rng, observers, resuming ? checkpoint_path : std::filesystem::path{});
  };
  auto summary = options.quiet ? train(silent) : train(progress);
  summary.seed = seed;
  summary.policy = options.values.at("policy");
  gcrl::nn::save_weights(out / "policy.safetensors", policy);
  if constexpr (requires { policy.target(); }) gcrl::nn::save_weights(out / "target.safetensors", policy.target());
  write_summary(out / "summary.json", summary, options, resuming);
  std::printf("final success ratio %.3f, final distance %.4f, %lld steps in %.1f s (%.0f gradient steps/s)\n",
              summary.final_evaluation.success_ratio, summary.final_evaluation.final_distance,
              static_cast<long long>(summary.steps), summary.wall_seconds, summary.train_steps_per_second);
  return 0;
}

// --policy NAME: a base preset and its options, in any order ("gated+tgt+vr").
struct PolicyChoice {
  std::string base;
  bool target_network = false;
  bool vicreg = false;
};

inline PolicyChoice parse_policy(const std::string& name) {
  static const char* const bases[] = {"mlp",         "full-s", "full-l", "full-s-goal-last", "full-l-goal-last",
                                      "constrained", "base",   "concat", "film",             "gated"};
  PolicyChoice choice;
  std::size_t start = 0;
  bool first = true;
  while (start <= name.size()) {
    const auto end = std::min(name.find('+', start), name.size());
    const std::string part = name.substr(start, end - start);
    if (first) {
      choice.base = part;
      if (std::find(std::begin(bases), std::end(bases), part) == std::end(bases))
        fail("unknown policy '" + name + "' (base '" + part + "')");
    } else if (part == "tgt" && !choice.target_network) {
      choice.target_network = true;
    } else if (part == "vr" && !choice.vicreg) {
      choice.vicreg = true;
    } else {
      fail("unknown or repeated policy option '+" + part + "' in '" + name + "' (options: +tgt, +vr)");
    }
    first = false;
    start = end + 1;
  }
  if (choice.base == "mlp" && choice.vicreg)
    fail("policy '" + name + "': +vr is for the transformer policies (VICReg acts on their decoded token)");
  return choice;
}

template <class Env, class Policy>
int run_with_target(const CommandLine& options, bool target_network) {
  if (target_network) return run<Env, gcrl::nn::TargetNetworkPolicy<Policy>>(options);
  return run<Env, Policy>(options);
}

template <class Env, template <bool> class Preset>
int run_transformer(const CommandLine& options, const PolicyChoice& choice) {
  using gcrl::nn::TransformerPolicy;
  if (choice.vicreg) return run_with_target<Env, TransformerPolicy<float, Env, Preset<true>>>(options, choice.target_network);
  return run_with_target<Env, TransformerPolicy<float, Env, Preset<false>>>(options, choice.target_network);
}

// The one place where a runtime name picks a compile-time type.
template <class Env>
int dispatch_policy(const CommandLine& options) {
  namespace presets = gcrl::nn::presets;
  const auto choice = parse_policy(options.values.at("policy"));
  if (choice.base == "mlp")
    return run_with_target<Env, gcrl::nn::GcslMlpPolicy<float, Env::obs_dim, Env::goal_dim, Env::num_actions>>(
        options, choice.target_network);
  if (choice.base == "full-s") return run_transformer<Env, presets::FullS>(options, choice);
  if (choice.base == "full-l") return run_transformer<Env, presets::FullL>(options, choice);
  if (choice.base == "full-s-goal-last") return run_transformer<Env, presets::FullSGoalLast>(options, choice);
  if (choice.base == "full-l-goal-last") return run_transformer<Env, presets::FullLGoalLast>(options, choice);
  if (choice.base == "constrained") return run_transformer<Env, presets::Constrained>(options, choice);
  if (choice.base == "base") return run_transformer<Env, presets::Base>(options, choice);
  if (choice.base == "concat") return run_transformer<Env, presets::Concat>(options, choice);
  if (choice.base == "film") return run_transformer<Env, presets::Film>(options, choice);
  return run_transformer<Env, presets::Gated>(options, choice);
}

// One per environment, each in its own translation unit.
int run_pointmass_empty(const CommandLine& options);
int run_pointmass_rooms(const CommandLine& options);
int run_lunar(const CommandLine& options);
int run_pusher(const CommandLine& options);
int run_door(const CommandLine& options);

}  // namespace gcsl_program
