// intrinsic: PPO on the goal-reaching gridworld, with the environment's sparse reward or with
// the intrinsic reward of eq. 32 from a goal-conditioned dynamics model (SPEC.md Arc 3).
//
//   intrinsic --env gridworld --method intrinsic-ppo --steps 50000 --seed 0 --out runs/intrinsic-0
//   intrinsic --env gridworld --method ppo           --steps 50000 --seed 0 --out runs/ppo-0
//
// --env pointmass-rooms goes past the report: the four-room point mass (9 actions) as a
// sparse-reward task (env::GoalReaching: reward 1 and the end of the episode on reaching the
// goal, 50 steps at most), the latent z its position, and the regression dynamics model
// nn::GoalDisplacementModel predicting the position's next step (include/gcrl/intrinsic.hpp).
//
// intrinsic-ppo first trains the state encoder (300 steps on one-hot boards) and the dynamics
// model, on --dynamics-data observation pairs (no actions) collected by a behaviour policy: a
// sparse-reward PPO agent trained first, as the report did, or the shortest path with ε-noise
// (include/gcrl/intrinsic.hpp). Those environment steps are not counted in --steps, as the
// report does not count its data-collection agent's. Writes OUT/curve.csv
// (step,success_ratio,episode_return,wall_seconds, one row per PPO update, over the training
// episodes that ended in it), OUT/summary.json, OUT/policy.safetensors and, for intrinsic-ppo,
// OUT/encoder.safetensors and OUT/dynamics.safetensors.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

#include "command_line.hpp"
#include "gcrl/core/retained_heap.hpp"
#include "gcrl/env/discretized.hpp"
#include "gcrl/env/point_mass.hpp"
#include "gcrl/intrinsic.hpp"

namespace {

const char* const usage = R"(usage: intrinsic [options]
  --env NAME             gridworld | pointmass-rooms               (default gridworld)
  --method NAME          ppo | intrinsic-ppo                       (default intrinsic-ppo)
  --steps N              environment steps of PPO                  (default 50000)
  --seed S               random seed                               (default 0)
  --out DIR              output folder                             (default runs/intrinsic-METHOD-SEED)
  --dynamics-data N      observation pairs for the dynamics model  (default 100000)
  --dynamics-epochs N    its training epochs                       (default 10)
  --behaviour NAME       ppo-agent | shortest-path (gridworld only):
                         who collects the dynamics model's data    (default ppo-agent, the report's)
  --behaviour-steps N    sparse-PPO steps that train the ppo-agent (default 50000)
  --behaviour-epsilon E  random-action share of shortest-path      (default 0.2)
  --value-clip on|off    PPO's clipped value loss                  (default on, the reference's)
  --reward-scale X       factor on the intrinsic reward            (default 1)
  --quiet                no progress bar
  --help                 this text
)";

using examples::CommandLine;

CommandLine command_line() {
  return CommandLine("intrinsic", usage,
                     {{"env", "gridworld"},
                      {"method", "intrinsic-ppo"},
                      {"steps", "50000"},
                      {"seed", "0"},
                      {"out", ""},
                      {"dynamics-data", "100000"},
                      {"dynamics-epochs", "10"},
                      {"behaviour-epsilon", "0.2"},
                      {"value-clip", "on"},
                      {"reward-scale", "1"},
                      {"behaviour", "ppo-agent"},
                      {"behaviour-steps", "50000"}});
}

[[noreturn]] void fail(const std::string& message) {
  std::fprintf(stderr, "intrinsic: %s\n\n%s", message.c_str(), usage);
  std::exit(2);
}

struct ModelReport {
  double encoder_accuracy = -1;
  double dynamics_accuracy = -1;        // held-out pairs of the behaviour policy
  double dynamics_path_accuracy = -1;   // held-out pairs of the noise-free path
  double pretrain_seconds = 0;
  double agent_success = -1;            // of the ppo-agent data policy, at the end of its training
  double dynamics_step_rms = -1;        // continuous latents: held-out RMS error of the predicted step
  double no_motion_rms = -1;            // and of predicting no motion, for scale
};

void write_summary(const std::filesystem::path& path, const CommandLine& options, const gcrl::algo::ppo::Result& result,
                   const ModelReport& models) {
  char buffer[1536];
  std::snprintf(buffer, sizeof buffer,
                "{\n  \"env\": \"%s\",\n  \"method\": \"%s\",\n  \"policy\": \"%s\",\n  \"seed\": %s,\n"
                "  \"steps\": %lld,\n  \"updates\": %lld,\n  \"episodes\": %lld,\n"
                "  \"final_success_ratio\": %.6f,\n  \"wall_seconds\": %.3f,\n  \"env_steps_per_second\": %.1f,\n"
                "  \"encoder_accuracy\": %.6f,\n  \"dynamics_next_cell_accuracy\": %.6f,\n"
                "  \"dynamics_path_accuracy\": %.6f,\n  \"pretrain_seconds\": %.3f,\n"
                "  \"dynamics_data\": %s,\n  \"behaviour_epsilon\": %s,\n  \"value_clip\": \"%s\",\n"
                "  \"reward_scale\": %s,\n  \"behaviour\": \"%s\",\n  \"behaviour_agent_success\": %.6f,\n"
                "  \"dynamics_step_rms\": %.6g,\n  \"no_motion_rms\": %.6g\n}\n",
                options.values.at("env").c_str(), options.values.at("method").c_str(),
                options.values.at("method").c_str(), options.values.at("seed").c_str(),
                static_cast<long long>(result.steps), static_cast<long long>(result.updates),
                static_cast<long long>(result.episodes), result.final_success_ratio, result.wall_seconds,
                result.wall_seconds > 0 ? double(result.steps) / result.wall_seconds : 0.0, models.encoder_accuracy,
                models.dynamics_accuracy, models.dynamics_path_accuracy, models.pretrain_seconds,
                options.values.at("dynamics-data").c_str(), options.values.at("behaviour-epsilon").c_str(),
                options.values.at("value-clip").c_str(), options.values.at("reward-scale").c_str(),
                options.values.at("behaviour").c_str(), models.agent_success, models.dynamics_step_rms,
                models.no_motion_rms);
  gcrl::replace_file_with_text(path, buffer);
}

// What both environments' runs read from the command line.
struct Settings {
  std::string method;
  std::uint64_t seed = 0;
  gcrl::algo::ppo::Config config;  // the reference's (cleanRL) defaults
  std::size_t data_size = 0;
  gcrl::intrinsic::FitConfig fit;
  double reward_scale = 1.0;
  std::filesystem::path out;
};

Settings read_settings(const CommandLine& options) {
  Settings settings;
  settings.method = options.values.at("method");
  if (settings.method != "ppo" && settings.method != "intrinsic-ppo")
    fail("--method must be ppo or intrinsic-ppo, got '" + settings.method + "'");
  settings.seed = static_cast<std::uint64_t>(options.integer("seed", 0));
  settings.config.total_steps = options.integer("steps", settings.config.batch_size());
  settings.data_size = static_cast<std::size_t>(options.integer("dynamics-data", 1000));
  settings.fit.epochs = static_cast<int>(options.integer("dynamics-epochs", 1));
  const std::string& value_clip = options.values.at("value-clip");
  if (value_clip != "on" && value_clip != "off") fail("--value-clip must be on or off, got '" + value_clip + "'");
  settings.config.clip_value_loss = value_clip == "on";
  settings.reward_scale = std::atof(options.values.at("reward-scale").c_str());
  if (!(settings.reward_scale > 0))
    fail("--reward-scale needs a positive number, got '" + options.values.at("reward-scale") + "'");
  settings.out = options.values.at("out");
  if (settings.out.empty()) settings.out = "runs/intrinsic-" + settings.method + "-" + std::to_string(settings.seed);
  std::filesystem::create_directories(settings.out);
  return settings;
}

// PPO on env with the run's curve and progress display.
template <class Env, class Policy>
gcrl::algo::ppo::Result train_ppo(const Env& env, Policy& policy, const Settings& settings, gcrl::Rng& rng,
                                  gcrl::algo::EpisodeCurveWriter& curve, const char* env_name, bool quiet) {
  namespace algo = gcrl::algo;
  std::fprintf(stderr, "intrinsic: %s, method %s (%zu policy parameters), seed %llu, %lld steps -> %s\n", env_name,
               settings.method.c_str(), policy.parameters().parameter_count(),
               static_cast<unsigned long long>(settings.seed), static_cast<long long>(settings.config.total_steps),
               settings.out.c_str());
  if (quiet) {
    algo::NoObserver silent;
    algo::ppo::Observers observers(curve, silent);
    return algo::ppo::train(env, policy, settings.config, rng, observers);
  }
  algo::ProgressBar progress;
  algo::ppo::Observers observers(curve, progress);
  auto result = algo::ppo::train(env, policy, settings.config, rng, observers);
  progress.on_finish({});
  return result;
}

// The report's data policy: a sparse-reward PPO agent trained first (its steps are not
// counted), sampling its actions.
template <class Task, class Policy>
Policy train_behaviour_agent(const CommandLine& options, gcrl::Rng& agent_rng, ModelReport& models) {
  Policy agent(agent_rng);
  gcrl::algo::ppo::Config agent_config;
  agent_config.total_steps = options.integer("behaviour-steps", agent_config.batch_size());
  const auto agent_result = gcrl::algo::ppo::train(Task{}, agent, agent_config, agent_rng);
  std::fprintf(stderr, "intrinsic: data agent (sparse PPO, %lld steps) success %.3f\n",
               static_cast<long long>(agent_result.steps), agent_result.final_success_ratio);
  models.agent_success = agent_result.final_success_ratio;
  return agent;
}

int run_gridworld(const CommandLine& options) {
  namespace intrinsic = gcrl::intrinsic;
  constexpr int N = 10;
  using Grid = gcrl::env::GridWorld<N>;
  using Policy = gcrl::nn::CategoricalActorCritic<float, Grid::obs_dim, Grid::num_actions>;
  const Settings settings = read_settings(options);
  const double epsilon = options.number("behaviour-epsilon", 0, 1);

  gcrl::Rng rng(settings.seed);                            // the policy and PPO: the same for both methods
  gcrl::Rng model_rng(settings.seed ^ 0x5eed5eed5eedULL);  // the encoder, the dynamics model and their data
  Policy policy(rng);
  ModelReport models;
  intrinsic::GridDynamicsModel<N> dynamics(model_rng, 1.0 / N);
  gcrl::algo::EpisodeCurveWriter curve(settings.out / "curve.csv");

  gcrl::algo::ppo::Result result;
  if (settings.method == "ppo") {
    result = train_ppo(Grid{}, policy, settings, rng, curve, "gridworld", options.quiet);
  } else {
    const auto start = std::chrono::steady_clock::now();
    intrinsic::GridEncoder<N> encoder(model_rng);
    intrinsic::fit_encoder<N>(encoder, 300, 32, 1e-3, model_rng);
    models.encoder_accuracy = intrinsic::encoder_accuracy<N>(encoder);
    // The data policy: the report's sparse-reward PPO agent, or the shortest path with ε-noise.
    intrinsic::TransitionData<N> data, held_out;
    const std::string& behaviour_name = options.values.at("behaviour");
    if (behaviour_name == "ppo-agent") {
      gcrl::Rng agent_rng = model_rng.split();
      Policy agent = train_behaviour_agent<Grid, Policy>(options, agent_rng, models);
      auto behaviour = [&](const Grid::Observation& observation, gcrl::Rng& r) { return agent.act(observation, r).action; };
      data = intrinsic::collect_transitions<N>(settings.data_size, behaviour, model_rng);
      held_out = intrinsic::collect_transitions<N>(10'000, behaviour, model_rng);
    } else if (behaviour_name == "shortest-path") {
      const intrinsic::ShortestPathBehaviour<N> behaviour{epsilon};
      data = intrinsic::collect_transitions<N>(settings.data_size, behaviour, model_rng);
      held_out = intrinsic::collect_transitions<N>(10'000, behaviour, model_rng);
    } else {
      fail("--behaviour must be ppo-agent or shortest-path, got '" + behaviour_name + "'");
    }
    const auto path = intrinsic::collect_transitions<N>(10'000, intrinsic::ShortestPathBehaviour<N>{0.0}, model_rng);
    const double loss = intrinsic::fit_dynamics_model<N>(dynamics, data, settings.fit, model_rng);
    models.dynamics_accuracy = intrinsic::next_cell_accuracy<N>(dynamics, held_out);
    models.dynamics_path_accuracy = intrinsic::next_cell_accuracy<N>(dynamics, path);
    models.pretrain_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    gcrl::nn::save_weights(settings.out / "encoder.safetensors", encoder);
    gcrl::nn::save_weights(settings.out / "dynamics.safetensors", dynamics);
    std::fprintf(stderr,
                 "intrinsic: encoder accuracy %.3f; dynamics model loss %.4f, next-cell accuracy %.3f (held-out "
                 "behaviour data), %.3f (noise-free path), %.1f s\n",
                 models.encoder_accuracy, loss, models.dynamics_accuracy, models.dynamics_path_accuracy,
                 models.pretrain_seconds);
    const intrinsic::GridNextCellPredictor<N> predictor{&dynamics};
    result = train_ppo(intrinsic::IntrinsicGridWorld<N>(Grid{}, predictor, settings.reward_scale), policy, settings,
                       rng, curve, "gridworld", options.quiet);
  }
  gcrl::nn::save_weights(settings.out / "policy.safetensors", policy);
  write_summary(settings.out / "summary.json", options, result, models);
  std::printf("final success ratio %.3f, %lld steps, %lld episodes in %.1f s\n", result.final_success_ratio,
              static_cast<long long>(result.steps), static_cast<long long>(result.episodes), result.wall_seconds);
  return 0;
}

// A GoalEnv as a sparse-reward task; the latent is the achieved goal (intrinsic.hpp's end).
template <gcrl::env::GoalEnv Env>
int run_goal_env(const CommandLine& options, const char* env_name) {
  namespace intrinsic = gcrl::intrinsic;
  using Task = gcrl::env::GoalReaching<Env>;
  using Policy = gcrl::nn::CategoricalActorCritic<float, Task::obs_dim, Task::num_actions>;
  const Settings settings = read_settings(options);
  if (options.values.at("behaviour") != "ppo-agent")
    fail("--behaviour " + options.values.at("behaviour") + " is for the gridworld; " + env_name +
         " takes ppo-agent");

  gcrl::Rng rng(settings.seed);
  gcrl::Rng model_rng(settings.seed ^ 0x5eed5eed5eedULL);
  Policy policy(rng);
  ModelReport models;
  // Inputs of order one for positions of order 0.5; steps of a few hundredths scaled up to one.
  intrinsic::DisplacementModel<Env> dynamics(model_rng, 2.0, 0.02);
  gcrl::algo::EpisodeCurveWriter curve(settings.out / "curve.csv");

  gcrl::algo::ppo::Result result;
  if (settings.method == "ppo") {
    result = train_ppo(Task{}, policy, settings, rng, curve, env_name, options.quiet);
  } else {
    const auto start = std::chrono::steady_clock::now();
    gcrl::Rng agent_rng = model_rng.split();
    Policy agent = train_behaviour_agent<Task, Policy>(options, agent_rng, models);
    auto behaviour = [&](const typename Task::Observation& observation, gcrl::Rng& r) {
      return agent.act(observation, r).action;
    };
    const auto data = intrinsic::collect_displacements<Env>(settings.data_size, behaviour, model_rng);
    const auto held_out = intrinsic::collect_displacements<Env>(10'000, behaviour, model_rng);
    const double loss = intrinsic::fit_displacement_model<Env>(dynamics, data, settings.fit, model_rng);
    const auto error = intrinsic::displacement_error<Env>(dynamics, held_out);
    models.dynamics_step_rms = error.model_rms;
    models.no_motion_rms = error.no_motion_rms;
    models.pretrain_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    gcrl::nn::save_weights(settings.out / "dynamics.safetensors", dynamics);
    std::fprintf(stderr,
                 "intrinsic: dynamics model loss %.4f; held-out RMS step error %.4g (predicting no motion: %.4g), "
                 "%.1f s\n",
                 loss, error.model_rms, error.no_motion_rms, models.pretrain_seconds);
    const intrinsic::DisplacementPredictor<Env> predictor{&dynamics};
    result = train_ppo(intrinsic::IntrinsicGoalReaching<Env>(Task{}, predictor, settings.reward_scale), policy,
                       settings, rng, curve, env_name, options.quiet);
  }
  gcrl::nn::save_weights(settings.out / "policy.safetensors", policy);
  write_summary(settings.out / "summary.json", options, result, models);
  std::printf("final success ratio %.3f, %lld steps, %lld episodes in %.1f s\n", result.final_success_ratio,
              static_cast<long long>(result.steps), static_cast<long long>(result.episodes), result.wall_seconds);
  return 0;
}

int run(const CommandLine& options) {
  const std::string& env = options.values.at("env");
  if (env == "gridworld") return run_gridworld(options);
  if (env == "pointmass-rooms")
    return run_goal_env<gcrl::env::Discretized<gcrl::env::PointMass<gcrl::env::Layout::Rooms>>>(options, "pointmass-rooms");
  fail("unknown environment '" + env + "'");
}

}  // namespace

int main(int argc, char** argv) {
  gcrl::retain_freed_memory();  // core/retained_heap.hpp
  auto options = command_line();
  options.parse_command_line(argc, argv);
  try {
    return run(options);
  } catch (const gcrl::Error& error) {
    std::fprintf(stderr, "%s\n", error.what());
    return 1;
  }
}
