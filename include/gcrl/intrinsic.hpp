// Umbrella for the intrinsic-reward arc (SPEC.md Arc 3): the gridworld, PPO with its
// actor-critics, the state encoder, the goal-conditioned dynamics model, and the glue that
// trains the two models from observation data and turns the dynamics model into eq. 32's reward.
//
// Data: trajectories of observations (x, y, goal x, goal y) without actions, collected by a
// documented behaviour policy, ShortestPathBehaviour: with probability 1 − ε it moves along
// the shortest path, vertical first (y toward the goal's y, then x toward the goal's x; the
// order of the reference notebook's state predictor), otherwise it takes a uniform random
// action. (The report collected 250k pairs with a trained PPO agent instead.) The dynamics
// model learns the next cell from (x, y, gx, gy) / N.
//
// The end of this file does the same for any GoalEnv run as a sparse-reward task
// (env::GoalReaching), with the achieved goal as the latent and a regression dynamics model.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <span>
#include <vector>

#include "gcrl/algo/episode_curve_writer.hpp"
#include "gcrl/algo/intrinsic_reward.hpp"
#include "gcrl/algo/ppo.hpp"
#include "gcrl/algo/progress_bar.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/retained_heap.hpp"
#include "gcrl/env/goal_env.hpp"
#include "gcrl/env/goal_reaching.hpp"
#include "gcrl/env/grid_world.hpp"
#include "gcrl/nn/actor_critic.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/cell_encoder.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/goal_displacement_model.hpp"
#include "gcrl/nn/goal_dynamics_model.hpp"

namespace gcrl::intrinsic {

template <int N>
using GridDynamicsModel = nn::GoalDynamicsModel<float, 4, 2, N>;
template <int N>
using GridEncoder = nn::CellEncoder<float, N * N, 64>;

// Shortest path, vertical first, with ε-uniform noise.
template <int N>
struct ShortestPathBehaviour {
  double epsilon = 0.2;

  static int shortest_path_action(const typename env::GridWorld<N>::Observation& observation) {
    const auto agent = env::GridWorld<N>::agent_cell(observation);
    const auto goal = env::GridWorld<N>::goal_cell(observation);
    if (agent.y != goal.y) return agent.y > goal.y ? 0 : 1;
    return agent.x > goal.x ? 2 : 3;
  }
  int operator()(const typename env::GridWorld<N>::Observation& observation, Rng& rng) const {
    if (rng.uniform() < epsilon) return static_cast<int>(rng.below(4));
    return shortest_path_action(observation);
  }
};

// (observation, next cell) pairs: the observation holds z_t (the cell) and g; no actions are kept.
template <int N>
struct TransitionData {
  std::vector<typename env::GridWorld<N>::Observation> observations;
  std::vector<typename env::GridWorld<N>::Cell> next_cells;
  std::size_t size() const { return observations.size(); }
};

// `count` steps of behaviour(observation, rng) → action in env, whole episodes back to back
// (the last one cut); record(observation, result) sees each step.
template <class Env, class Behaviour, class Record>
void roll_out(Env& env, std::size_t count, const Behaviour& behaviour, Rng& rng, Record&& record) {
  auto observation = env.reset(rng);
  for (std::size_t i = 0; i < count; ++i) {
    const auto result = env.step(behaviour(observation, rng));
    record(observation, result);
    observation = (result.terminated || result.truncated) ? env.reset(rng) : result.observation;
  }
}

template <int N, class Behaviour>
TransitionData<N> collect_transitions(std::size_t count, const Behaviour& behaviour, Rng& rng) {
  TransitionData<N> data;
  data.observations.reserve(count);
  data.next_cells.reserve(count);
  env::GridWorld<N> grid;
  roll_out(grid, count, behaviour, rng, [&](const auto& observation, const auto&) {
    data.observations.push_back(observation);
    data.next_cells.push_back(grid.agent());
  });
  return data;
}

// The reference: Adam 1e-3, batch 32, 10 epochs over 250k pairs (78k steps). Here Adam starts
// at 5e-3 and is annealed linearly to 0, which reaches a stable accuracy in fewer steps.
struct FitConfig {
  int epochs = 10;
  int batch_size = 32;
  double learning_rate = 5e-3;
};

// Minibatch training shared by the dynamics models: config.epochs shuffled passes over `size`
// examples in batches of config.batch_size (the last partial batch dropped), Adam annealed
// linearly to 0 over the run (the last epochs settle instead of jittering).
// loss_of_batch(indices) loads those examples and returns the model's accumulate_gradients.
// Returns the mean loss of the last epoch.
template <class Model, class LossOfBatch>
double fit_in_minibatches(Model& model, std::size_t size, const FitConfig& config, Rng& rng,
                          LossOfBatch&& loss_of_batch) {
  nn::Adam<float> optimizer(model.parameters(), nn::AdamConfig{config.learning_rate, 0.9, 0.999, 1e-8, 0.0});
  std::vector<std::size_t> order(size);
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  const auto batch = static_cast<std::size_t>(config.batch_size);
  double epoch_loss = 0.0;
  const auto total_steps = std::int64_t(config.epochs) * std::int64_t(order.size() / batch);
  std::int64_t step = 0;
  for (int epoch = 0; epoch < config.epochs; ++epoch) {
    for (std::size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[rng.below(i)]);
    double total = 0.0;
    std::size_t batches = 0;
    for (std::size_t start = 0; start + batch <= order.size(); start += batch) {
      optimizer.set_learning_rate(config.learning_rate * (1.0 - double(step++) / double(total_steps)));
      model.parameters().zero_grad();
      total += loss_of_batch(std::span<const std::size_t>(order.data() + start, batch));
      optimizer.step(model.parameters());
      ++batches;
    }
    epoch_loss = batches > 0 ? total / double(batches) : 0.0;
  }
  return epoch_loss;
}

// Supervised training of the dynamics model on (x, y, gx, gy) → (next x, next y). Returns the
// mean loss of the last epoch.
template <int N>
double fit_dynamics_model(GridDynamicsModel<N>& model, const TransitionData<N>& data, const FitConfig& config,
                          Rng& rng) {
  Rows<float, 4> inputs(config.batch_size, 4);
  std::vector<int> targets(std::size_t(config.batch_size) * 2);
  return fit_in_minibatches(model, data.size(), config, rng, [&](std::span<const std::size_t> indices) {
    for (std::size_t k = 0; k < indices.size(); ++k) {
      const std::size_t i = indices[k];
      inputs.row(Eigen::Index(k)) = data.observations[i].transpose().template cast<float>();
      targets[2 * k] = data.next_cells[i].x;
      targets[2 * k + 1] = data.next_cells[i].y;
    }
    return model.accumulate_gradients(inputs, targets);
  });
}

// Share of pairs whose next cell (both coordinates) the model predicts exactly.
template <int N>
double next_cell_accuracy(const GridDynamicsModel<N>& model, const TransitionData<N>& data) {
  std::size_t correct = 0;
  for (std::size_t i = 0; i < data.size(); ++i) {
    const auto predicted = model.predict(data.observations[i]);
    if (predicted[0] == data.next_cells[i].x && predicted[1] == data.next_cells[i].y) ++correct;
  }
  return data.size() > 0 ? double(correct) / double(data.size()) : 0.0;
}

// Self-supervised training of the encoder on uniformly drawn cells (Adam 1e-3, batch 32,
// 300 steps in the reference). Returns the last batch's loss.
template <int N>
double fit_encoder(GridEncoder<N>& encoder, int steps, int batch_size, double learning_rate, Rng& rng) {
  nn::Adam<float> optimizer(encoder.parameters(), nn::AdamConfig{learning_rate, 0.9, 0.999, 1e-8, 0.0});
  Rows<float, N * N> boards(batch_size, N * N);
  std::vector<int> cells(static_cast<std::size_t>(batch_size));
  double loss = 0.0;
  for (int step = 0; step < steps; ++step) {
    boards.setZero();
    for (int k = 0; k < batch_size; ++k) {
      cells[std::size_t(k)] = static_cast<int>(rng.below(N * N));
      boards(k, cells[std::size_t(k)]) = 1.0f;
    }
    encoder.parameters().zero_grad();
    loss = encoder.accumulate_gradients(boards, cells);
    optimizer.step(encoder.parameters());
  }
  return loss;
}

template <int N>
double encoder_accuracy(const GridEncoder<N>& encoder) {
  int correct = 0;
  for (int cell = 0; cell < N * N; ++cell) {
    Vec<double, N * N> board = Vec<double, N * N>::Zero();
    board[cell] = 1.0;
    if (encoder.classify(board) == cell) ++correct;
  }
  return double(correct) / (N * N);
}

// The dynamics model as eq. 32's predictor on the gridworld: ẑ_{t+1} is the predicted next
// cell (x, y), z the cell of an observation, as the reference computes the reward.
template <int N>
struct GridNextCellPredictor {
  const GridDynamicsModel<N>* model = nullptr;

  Vec<double, 2> predict_next(const typename env::GridWorld<N>::Observation& observation) const {
    const auto cell = model->predict(observation);
    return Vec<double, 2>(double(cell[0]), double(cell[1]));
  }
  static Vec<double, 2> latent(const typename env::GridWorld<N>::Observation& observation) {
    return observation.template head<2>();
  }
};

template <int N>
using IntrinsicGridWorld = algo::IntrinsicReward<env::GridWorld<N>, GridNextCellPredictor<N>>;

// ---- any GoalEnv: the latent is the achieved goal ----------------------------------------
//
// Beyond the gridworld (the report stops there): for a GoalEnv run as a sparse-reward task
// (env::GoalReaching), z is the achieved goal (for the point mass its position), and the
// dynamics model is the regression nn::GoalDisplacementModel over (z_t, g), which predicts
// the step z_{t+1} − z_t. Eq. 32 then reads r_t = −‖z_t + P(z_t, g) − z_{t+1}‖².

template <env::GoalEnv Env>
using DisplacementModel = nn::GoalDisplacementModel<float, 2 * Env::goal_dim, Env::goal_dim>;

// (z_t, g) of an observation of GoalReaching<Env>.
template <env::GoalEnv Env>
Vec<double, 2 * Env::goal_dim> latent_and_goal(const typename env::GoalReaching<Env>::Observation& observation) {
  using Task = env::GoalReaching<Env>;
  Vec<double, 2 * Env::goal_dim> joined;
  joined << Env::achieved_goal(Task::inner_observation(observation)), Task::goal_of(observation);
  return joined;
}

// ((z_t, g), z_{t+1} − z_t) pairs; no actions are kept.
template <env::GoalEnv Env>
struct DisplacementData {
  std::vector<Vec<double, 2 * Env::goal_dim>> inputs;
  std::vector<Vec<double, Env::goal_dim>> steps;
  std::size_t size() const { return inputs.size(); }
};

// behaviour(observation of GoalReaching<Env>, rng) → action, for `count` steps.
template <env::GoalEnv Env, class Behaviour>
DisplacementData<Env> collect_displacements(std::size_t count, const Behaviour& behaviour, Rng& rng) {
  DisplacementData<Env> data;
  data.inputs.reserve(count);
  data.steps.reserve(count);
  env::GoalReaching<Env> task;
  roll_out(task, count, behaviour, rng, [&](const auto& observation, const auto& result) {
    const auto input = latent_and_goal<Env>(observation);
    data.inputs.push_back(input);
    data.steps.push_back(latent_and_goal<Env>(result.observation).template head<Env::goal_dim>() -
                         input.template head<Env::goal_dim>());
  });
  return data;
}

template <env::GoalEnv Env>
double fit_displacement_model(DisplacementModel<Env>& model, const DisplacementData<Env>& data,
                              const FitConfig& config, Rng& rng) {
  constexpr int G = Env::goal_dim;
  Rows<float, 2 * G> inputs(config.batch_size, 2 * G);
  Rows<float, G> steps(config.batch_size, G);
  return fit_in_minibatches(model, data.size(), config, rng, [&](std::span<const std::size_t> indices) {
    for (std::size_t k = 0; k < indices.size(); ++k) {
      inputs.row(Eigen::Index(k)) = data.inputs[indices[k]].transpose().template cast<float>();
      steps.row(Eigen::Index(k)) = data.steps[indices[k]].transpose().template cast<float>();
    }
    return model.accumulate_gradients(inputs, steps);
  });
}

// Root mean square of the prediction error ‖P(z_t, g) − (z_{t+1} − z_t)‖ over the pairs, and,
// for scale, of the steps themselves (the error of predicting no motion).
struct DisplacementError {
  double model_rms = 0.0;
  double no_motion_rms = 0.0;
};

template <env::GoalEnv Env>
DisplacementError displacement_error(const DisplacementModel<Env>& model, const DisplacementData<Env>& data) {
  DisplacementError error;
  for (std::size_t i = 0; i < data.size(); ++i) {
    error.model_rms += (model.predict_step(data.inputs[i]) - data.steps[i]).squaredNorm();
    error.no_motion_rms += data.steps[i].squaredNorm();
  }
  const double n = double(std::max<std::size_t>(data.size(), 1));
  error.model_rms = std::sqrt(error.model_rms / n);
  error.no_motion_rms = std::sqrt(error.no_motion_rms / n);
  return error;
}

// The displacement model as eq. 32's predictor on GoalReaching<Env>.
template <env::GoalEnv Env>
struct DisplacementPredictor {
  const DisplacementModel<Env>* model = nullptr;

  Vec<double, Env::goal_dim> predict_next(const typename env::GoalReaching<Env>::Observation& observation) const {
    const auto input = latent_and_goal<Env>(observation);
    return input.template head<Env::goal_dim>() + model->predict_step(input);
  }
  static Vec<double, Env::goal_dim> latent(const typename env::GoalReaching<Env>::Observation& observation) {
    return Env::achieved_goal(env::GoalReaching<Env>::inner_observation(observation));
  }
};

template <env::GoalEnv Env>
using IntrinsicGoalReaching = algo::IntrinsicReward<env::GoalReaching<Env>, DisplacementPredictor<Env>>;

}  // namespace gcrl::intrinsic
