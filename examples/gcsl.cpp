// gcsl: train a goal-conditioned policy with GCSL on a built-in environment.
//
//   gcsl --env pointmass-empty --policy mlp --steps 200000 --seed 0 --out runs/empty-0
//   gcsl --resume runs/empty-0            (continues an interrupted run)
//
// Writes OUT/curve.csv, OUT/checkpoint.safetensors (the whole run), OUT/policy.safetensors
// (the final weights, PyTorch state_dict names) and OUT/summary.json. The run's settings are
// kept in OUT/arguments.txt so that --resume needs nothing else.
#include <sys/resource.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "gcrl/gcsl.hpp"

namespace {

const char* const usage = R"(usage: gcsl [options]
  --env NAME           pointmass-empty | pointmass-rooms | lunar | pusher | door
                                                                   (default pointmass-empty)
  --policy NAME        mlp                                         (default mlp)
  --steps N            environment steps                           (default 200000)
  --seed S             random seed                                 (default 0)
  --out DIR            output folder                               (default runs/ENV-POLICY-SEED)
  --eval-every N       steps between evaluations                   (default 2000)
  --eval-episodes N    greedy episodes per evaluation              (default 50)
  --collection MODE    greedy | sample, after the random phase     (default greedy)
  --threads N          threads for the matrix products             (default 1)
  --resume DIR         continue the run saved in DIR (its settings; --steps may extend it)
  --quiet              no progress bar
  --help               this text
)";

struct Options {
  std::map<std::string, std::string> values{{"env", "pointmass-empty"}, {"policy", "mlp"},     {"steps", "200000"},
                                            {"seed", "0"},               {"eval-every", "2000"}, {"eval-episodes", "50"},
                                            {"collection", "greedy"},    {"threads", "1"},       {"out", ""}};
  bool quiet = false;
  std::string resume;
};

[[noreturn]] void fail(const std::string& message) {
  std::fprintf(stderr, "gcsl: %s\n\n%s", message.c_str(), usage);
  std::exit(2);
}

std::int64_t integer_option(const Options& options, const std::string& name, std::int64_t min) {
  const std::string& text = options.values.at(name);
  std::size_t used = 0;
  long long value = 0;
  try {
    value = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != text.size() || text.empty() || value < min)
    fail("--" + name + " needs an integer >= " + std::to_string(min) + ", got '" + text + "'");
  return value;
}

void parse_flags(const std::vector<std::string>& arguments, Options& options) {
  for (std::size_t i = 0; i < arguments.size(); ++i) {
    const std::string& flag = arguments[i];
    if (flag == "--help" || flag == "-h") {
      std::fputs(usage, stdout);
      std::exit(0);
    }
    if (flag == "--quiet") {
      options.quiet = true;
      continue;
    }
    if (flag.rfind("--", 0) != 0) fail("unexpected argument '" + flag + "'");
    const std::string name = flag.substr(2);
    if (name != "resume" && !options.values.count(name)) fail("unknown option '" + flag + "'");
    if (i + 1 >= arguments.size()) fail("option '" + flag + "' needs a value");
    if (name == "resume")
      options.resume = arguments[++i];
    else
      options.values[name] = arguments[++i];
  }
}

// The settings a run was started with, so --resume can restore them.
void save_arguments(const std::filesystem::path& path, const Options& options) {
  std::ofstream out(path);
  for (const auto& [name, value] : options.values) out << name << ' ' << value << '\n';
}

void load_arguments(const std::filesystem::path& path, Options& options) {
  std::ifstream in(path);
  if (!in) fail("cannot resume: '" + path.string() + "' not found (not a gcsl output folder?)");
  std::string name, value;
  while (in >> name >> value)
    if (options.values.count(name)) options.values[name] = value;
}

void write_summary(const std::filesystem::path& path, const gcrl::algo::TrainingSummary& summary,
                   const Options& options, bool resumed) {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  const auto temporary = path.string() + ".tmp";
  {
    std::ofstream out(temporary);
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
                  resumed ? "true" : "false", double(usage.ru_maxrss) / 1024.0);
    out << buffer;
  }
  std::filesystem::rename(temporary, path);
}

template <class Env, class Policy>
int run(const Options& options) {
  namespace algo = gcrl::algo;
  const auto seed = static_cast<std::uint64_t>(integer_option(options, "seed", 0));
  algo::gcsl::Config config;
  config.total_steps = integer_option(options, "steps", 1);
  config.eval_every = integer_option(options, "eval-every", 1);
  config.eval_episodes = static_cast<int>(integer_option(options, "eval-episodes", 1));
  const std::string& collection = options.values.at("collection");
  if (collection != "sample" && collection != "greedy") fail("--collection must be sample or greedy");
  config.collection = collection == "sample" ? gcrl::ActionMode::Sample : gcrl::ActionMode::Greedy;
  gcrl::nn::set_num_threads(static_cast<int>(integer_option(options, "threads", 1)));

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
  save_arguments(out / "arguments.txt", options);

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
  write_summary(out / "summary.json", summary, options, resuming);
  std::printf("final success ratio %.3f, final distance %.4f, %lld steps in %.1f s (%.0f gradient steps/s)\n",
              summary.final_evaluation.success_ratio, summary.final_evaluation.final_distance,
              static_cast<long long>(summary.steps), summary.wall_seconds, summary.train_steps_per_second);
  return 0;
}

// The one place where a runtime name picks a compile-time type.
template <class Env>
int dispatch_policy(const Options& options) {
  const std::string& policy = options.values.at("policy");
  if (policy == "mlp") return run<Env, gcrl::nn::GcslMlpPolicy<float, Env::obs_dim, Env::goal_dim, Env::num_actions>>(options);
  fail("unknown policy '" + policy + "'");
}

int dispatch_env(const Options& options) {
  using gcrl::env::Discretized;
  using gcrl::env::Layout;
  using gcrl::env::PointMass;
  const std::string& env = options.values.at("env");
  if (env == "pointmass-empty") return dispatch_policy<Discretized<PointMass<Layout::Empty>>>(options);
  if (env == "pointmass-rooms") return dispatch_policy<Discretized<PointMass<Layout::Rooms>>>(options);
  if (env == "lunar") return dispatch_policy<gcrl::env::LunarGoal>(options);
  if (env == "pusher") return dispatch_policy<Discretized<gcrl::env::Pusher>>(options);
  if (env == "door") return dispatch_policy<Discretized<gcrl::env::Door>>(options);
  fail("unknown environment '" + env + "'");
}

}  // namespace

int main(int argc, char** argv) {
  Options options;
  const std::vector<std::string> arguments(argv + 1, argv + argc);
  parse_flags(arguments, options);
  if (!options.resume.empty()) {
    // The saved settings first, then whatever this command line changes.
    Options saved;
    load_arguments(std::filesystem::path(options.resume) / "arguments.txt", saved);
    saved.resume = options.resume;
    saved.quiet = options.quiet;
    parse_flags(arguments, saved);
    saved.values["out"] = options.resume;
    options = saved;
  }
  if (options.values.at("out").empty())
    options.values["out"] = "runs/" + options.values.at("env") + "-" + options.values.at("policy") + "-" +
                            options.values.at("seed");
  try {
    return dispatch_env(options);
  } catch (const gcrl::Error& error) {
    std::fprintf(stderr, "\n%s\n", error.what());
    return 1;
  }
}
