// intrinsic: PPO on the goal-reaching gridworld, with the environment's sparse reward or with
// the intrinsic reward of eq. 32 from a goal-conditioned dynamics model (SPEC.md Arc 3).
//
//   intrinsic --env gridworld --method intrinsic-ppo --steps 50000 --seed 0 --out runs/intrinsic-0
//   intrinsic --env gridworld --method ppo           --steps 50000 --seed 0 --out runs/ppo-0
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
#include <fstream>
#include <string>

#include "command_line.hpp"
#include "gcrl/intrinsic.hpp"

namespace {

const char* const usage = R"(usage: intrinsic [options]
  --env NAME             gridworld                                 (default gridworld)
  --method NAME          ppo | intrinsic-ppo                       (default intrinsic-ppo)
  --steps N              environment steps of PPO                  (default 50000)
  --seed S               random seed                               (default 0)
  --out DIR              output folder                             (default runs/intrinsic-METHOD-SEED)
  --dynamics-data N      observation pairs for the dynamics model  (default 100000)
  --dynamics-epochs N    its training epochs                       (default 10)
  --behaviour NAME       ppo-agent | shortest-path: who collects the
                         dynamics model's data                     (default ppo-agent, the report's)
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
};

void write_summary(const std::filesystem::path& path, const CommandLine& options, const gcrl::algo::ppo::Result& result,
                   const ModelReport& models) {
  const auto temporary = path.string() + ".tmp";
  {
    std::ofstream out(temporary);
    char buffer[1536];
    std::snprintf(buffer, sizeof buffer,
                  "{\n  \"env\": \"%s\",\n  \"method\": \"%s\",\n  \"policy\": \"%s\",\n  \"seed\": %s,\n"
                  "  \"steps\": %lld,\n  \"updates\": %lld,\n  \"episodes\": %lld,\n"
                  "  \"final_success_ratio\": %.6f,\n  \"wall_seconds\": %.3f,\n  \"env_steps_per_second\": %.1f,\n"
                  "  \"encoder_accuracy\": %.6f,\n  \"dynamics_next_cell_accuracy\": %.6f,\n"
                  "  \"dynamics_path_accuracy\": %.6f,\n  \"pretrain_seconds\": %.3f,\n"
                  "  \"dynamics_data\": %s,\n  \"behaviour_epsilon\": %s,\n  \"value_clip\": \"%s\",\n"
                  "  \"reward_scale\": %s,\n  \"behaviour\": \"%s\",\n  \"behaviour_agent_success\": %.6f\n}\n",
                  options.values.at("env").c_str(), options.values.at("method").c_str(),
                  options.values.at("method").c_str(), options.values.at("seed").c_str(),
                  static_cast<long long>(result.steps), static_cast<long long>(result.updates),
                  static_cast<long long>(result.episodes), result.final_success_ratio, result.wall_seconds,
                  result.wall_seconds > 0 ? double(result.steps) / result.wall_seconds : 0.0, models.encoder_accuracy,
                  models.dynamics_accuracy, models.dynamics_path_accuracy, models.pretrain_seconds,
                  options.values.at("dynamics-data").c_str(), options.values.at("behaviour-epsilon").c_str(),
                  options.values.at("value-clip").c_str(), options.values.at("reward-scale").c_str(),
                  options.values.at("behaviour").c_str(), models.agent_success);
    out << buffer;
  }
  std::filesystem::rename(temporary, path);
}

int run(const CommandLine& options) {
  namespace algo = gcrl::algo;
  namespace intrinsic = gcrl::intrinsic;
  constexpr int N = 10;
  using Grid = gcrl::env::GridWorld<N>;
  using Policy = gcrl::nn::CategoricalActorCritic<float, Grid::obs_dim, Grid::num_actions>;

  if (options.values.at("env") != "gridworld") fail("unknown environment '" + options.values.at("env") + "'");
  const std::string& method = options.values.at("method");
  if (method != "ppo" && method != "intrinsic-ppo") fail("--method must be ppo or intrinsic-ppo, got '" + method + "'");
  const auto seed = static_cast<std::uint64_t>(options.integer("seed", 0));
  algo::ppo::Config config;  // the reference's (cleanRL) defaults
  config.total_steps = options.integer("steps", config.batch_size());
  const auto data_size = static_cast<std::size_t>(options.integer("dynamics-data", 1000));
  const int epochs = static_cast<int>(options.integer("dynamics-epochs", 1));
  const double epsilon = options.number("behaviour-epsilon", 0, 1);
  const std::string& value_clip = options.values.at("value-clip");
  if (value_clip != "on" && value_clip != "off") fail("--value-clip must be on or off, got '" + value_clip + "'");
  config.clip_value_loss = value_clip == "on";
  const double reward_scale = std::atof(options.values.at("reward-scale").c_str());
  if (!(reward_scale > 0)) fail("--reward-scale needs a positive number, got '" + options.values.at("reward-scale") + "'");
  std::filesystem::path out = options.values.at("out");
  if (out.empty()) out = "runs/intrinsic-" + method + "-" + std::to_string(seed);
  std::filesystem::create_directories(out);

  gcrl::Rng rng(seed);                              // the policy and PPO: the same for both methods
  gcrl::Rng model_rng(seed ^ 0x5eed5eed5eedULL);    // the encoder, the dynamics model and their data
  Policy policy(rng);
  ModelReport models;
  intrinsic::GridDynamicsModel<N> dynamics(model_rng, 1.0 / N);
  algo::EpisodeCurveWriter curve(out / "curve.csv");
  algo::ProgressBar progress;
  algo::NoObserver silent;

  auto train = [&](const auto& env) {
    std::fprintf(stderr, "intrinsic: %s, method %s (%zu policy parameters), seed %llu, %lld steps -> %s\n",
                 "gridworld", method.c_str(), policy.parameters().parameter_count(),
                 static_cast<unsigned long long>(seed), static_cast<long long>(config.total_steps), out.c_str());
    if (options.quiet) {
      algo::ppo::Observers observers(curve, silent);
      return algo::ppo::train(env, policy, config, rng, observers);
    }
    algo::ppo::Observers observers(curve, progress);
    auto result = algo::ppo::train(env, policy, config, rng, observers);
    progress.on_finish({});
    return result;
  };

  algo::ppo::Result result;
  if (method == "ppo") {
    result = train(Grid{});
  } else {
    const auto start = std::chrono::steady_clock::now();
    intrinsic::GridEncoder<N> encoder(model_rng);
    intrinsic::fit_encoder<N>(encoder, 300, 32, 1e-3, model_rng);
    models.encoder_accuracy = intrinsic::encoder_accuracy<N>(encoder);
    // The data policy: a sparse-reward PPO agent trained first (the report's agent_simple.pt;
    // its steps are not counted), sampling its actions, or the shortest path with ε-noise.
    intrinsic::TransitionData<N> data, held_out;
    const std::string& behaviour_name = options.values.at("behaviour");
    if (behaviour_name == "ppo-agent") {
      gcrl::Rng agent_rng = model_rng.split();
      Policy agent(agent_rng);
      algo::ppo::Config agent_config;
      agent_config.total_steps = options.integer("behaviour-steps", agent_config.batch_size());
      const auto agent_result = algo::ppo::train(Grid{}, agent, agent_config, agent_rng);
      std::fprintf(stderr, "intrinsic: data agent (sparse PPO, %lld steps) success %.3f\n",
                   static_cast<long long>(agent_result.steps), agent_result.final_success_ratio);
      models.agent_success = agent_result.final_success_ratio;
      auto behaviour = [&](const Grid::Observation& observation, gcrl::Rng& r) { return agent.act(observation, r).action; };
      data = intrinsic::collect_transitions<N>(data_size, behaviour, model_rng);
      held_out = intrinsic::collect_transitions<N>(10'000, behaviour, model_rng);
    } else if (behaviour_name == "shortest-path") {
      const intrinsic::ShortestPathBehaviour<N> behaviour{epsilon};
      data = intrinsic::collect_transitions<N>(data_size, behaviour, model_rng);
      held_out = intrinsic::collect_transitions<N>(10'000, behaviour, model_rng);
    } else {
      fail("--behaviour must be ppo-agent or shortest-path, got '" + behaviour_name + "'");
    }
    const auto path = intrinsic::collect_transitions<N>(10'000, intrinsic::ShortestPathBehaviour<N>{0.0}, model_rng);
    intrinsic::FitConfig fit;
    fit.epochs = epochs;
    const double loss = intrinsic::fit_dynamics_model<N>(dynamics, data, fit, model_rng);
    models.dynamics_accuracy = intrinsic::next_cell_accuracy<N>(dynamics, held_out);
    models.dynamics_path_accuracy = intrinsic::next_cell_accuracy<N>(dynamics, path);
    models.pretrain_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    gcrl::nn::save_weights(out / "encoder.safetensors", encoder);
    gcrl::nn::save_weights(out / "dynamics.safetensors", dynamics);
    std::fprintf(stderr,
                 "intrinsic: encoder accuracy %.3f; dynamics model loss %.4f, next-cell accuracy %.3f (held-out "
                 "behaviour data), %.3f (noise-free path), %.1f s\n",
                 models.encoder_accuracy, loss, models.dynamics_accuracy, models.dynamics_path_accuracy,
                 models.pretrain_seconds);
    const intrinsic::GridNextCellPredictor<N> predictor{&dynamics};
    result = train(intrinsic::IntrinsicGridWorld<N>(Grid{}, predictor, reward_scale));
  }
  gcrl::nn::save_weights(out / "policy.safetensors", policy);
  write_summary(out / "summary.json", options, result, models);
  std::printf("final success ratio %.3f, %lld steps, %lld episodes in %.1f s\n", result.final_success_ratio,
              static_cast<long long>(result.steps), static_cast<long long>(result.episodes), result.wall_seconds);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  auto options = command_line();
  options.parse_command_line(argc, argv);
  try {
    return run(options);
  } catch (const gcrl::Error& error) {
    std::fprintf(stderr, "%s\n", error.what());
    return 1;
  }
}
