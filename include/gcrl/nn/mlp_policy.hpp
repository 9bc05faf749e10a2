// The GCSL baseline policy (Ghosh et al. 2021): logits = MLP(concat(obs, goal)),
// concat → 400 → ReLU → 300 → ReLU → NumActions by default, trained by cross-entropy on
// relabelled actions; acts greedily (argmax) or by sampling the softmax.
// Tensor names match the PyTorch twin `self.net = nn.Sequential(...)`: "net.0.weight", ...
#pragma once

#include <span>

#include "gcrl/core/categorical.hpp"
#include "gcrl/core/error.hpp"
#include "gcrl/core/goal_conditioned_batch.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/predicted_actions.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/nn/batch_halves.hpp"
#include "gcrl/nn/losses.hpp"
#include "gcrl/nn/mlp.hpp"
#include "gcrl/nn/thread_pool.hpp"

namespace gcrl::nn {

template <class S, int ObsDim, int GoalDim, int NumActions, int... Hidden>
class MlpPolicy {
 public:
  using Scalar = S;
  static constexpr int obs_dim = ObsDim;
  static constexpr int goal_dim = GoalDim;
  static constexpr int num_actions = NumActions;
  static constexpr int input_dim = ObsDim + GoalDim;
  static constexpr bool needs_trajectories = false;
  using Network = Mlp<S, ReLU, input_dim, Hidden..., NumActions>;
  using Batch = GoalConditionedBatch<S, ObsDim, GoalDim>;
  using Logits = RowVec<S, NumActions>;

  explicit MlpPolicy(Rng& rng)
      : arena_(Network::arena_size), network_(arena_, "net"), halves_(arena_, "net") {
    network_.init_default(rng);
  }
  MlpPolicy(const MlpPolicy&) = delete;
  MlpPolicy& operator=(const MlpPolicy&) = delete;

  ParameterArena<S>& parameters() { return arena_; }
  const ParameterArena<S>& parameters() const { return arena_; }
  Network& network() { return network_; }
  const Network& network() const { return network_; }

  // Mean cross-entropy of the batch's target actions; adds its gradient to the arena's.
  S accumulate_gradients(const Batch& batch) {
    const int size = batch.size();
    if (pool_threads() >= 2 && size >= 2 * min_rows_per_half) return accumulate_in_halves(batch);
    train_input_.resize(size, input_dim);
    train_input_.template leftCols<ObsDim>() = batch.observations;
    train_input_.template rightCols<GoalDim>() = batch.goals;
    const auto& logits = network_.forward(train_input_, train_workspace_);
    predictions_.clear();
    predictions_.add(logits);
    const S loss = softmax_cross_entropy<S, NumActions>(logits, batch.actions, train_workspace_.output_gradient());
    network_.backward(train_input_, train_workspace_, nullptr);
    return loss;
  }

  // What the last accumulate_gradients predicted for its batch's rows.
  const PredictedActions<NumActions>& batch_predictions() const { return predictions_; }

  void reset_episode() {}

  // Batches of at least twice this many rows are split between two threads (see below).
  static constexpr int min_rows_per_half = 32;

  // Batch-1 logits of one (observation, goal); no allocation after the first call.
  template <class ObsVec, class GoalVec>
  const Logits& logits(const ObsVec& observation, const GoalVec& goal) {
    act_input_.resize(1, input_dim);
    for (int i = 0; i < ObsDim; ++i) act_input_(0, i) = S(observation[i]);
    for (int i = 0; i < GoalDim; ++i) act_input_(0, ObsDim + i) = S(goal[i]);
    last_logits_ = network_.forward(act_input_, act_workspace_).row(0);
    return last_logits_;
  }

  // The last logits() call's observation toward another goal (the goal-sensitivity check).
  template <class GoalVec>
  const Logits& logits_with_goal(const GoalVec& goal) {
    if (act_input_.rows() == 0) throw Error("logits_with_goal needs a logits() call first");
    for (int i = 0; i < GoalDim; ++i) act_input_(0, ObsDim + i) = S(goal[i]);
    last_logits_ = network_.forward(act_input_, act_workspace_).row(0);
    return last_logits_;
  }

  template <class ObsVec, class GoalVec>
  int act(const ObsVec& observation, const GoalVec& goal, ActionMode mode, Rng& rng) {
    return select_action(logits(observation, goal), mode, rng);
  }

 private:
  // Two threads: each runs forward and backward on its half of the batch (batch_halves.hpp).
  S accumulate_in_halves(const Batch& batch) {
    const int size = batch.size();
    S losses[2] = {S(0), S(0)};
    PredictedActions<NumActions> predicted[2];
    halves_.run(arena_, network_, [&](int part, Network& network) noexcept {
      const int first = Halves::first_row(part, size), rows = Halves::row_count(part, size);
      Rows<S, input_dim>& input = part == 0 ? train_input_ : replica_input_;
      typename Network::Workspace& ws = part == 0 ? train_workspace_ : replica_workspace_;
      input.resize(rows, input_dim);
      input.template leftCols<ObsDim>() = batch.observations.middleRows(first, rows);
      input.template rightCols<GoalDim>() = batch.goals.middleRows(first, rows);
      const auto& logits = network.forward(input, ws);
      predicted[part].add(logits);
      const std::span<const int> actions(batch.actions.data() + first, std::size_t(rows));
      const S share = S(rows) / S(size);  // each half's mean, weighted into the batch mean
      losses[part] = share * softmax_cross_entropy<S, NumActions>(logits, actions, ws.output_gradient());
      ws.output_gradient() *= share;
      network.backward(input, ws, nullptr);
    });
    predictions_ = predicted[0];
    predictions_.add(predicted[1]);
    return losses[0] + losses[1];
  }

  using Halves = BatchHalves<S, Network>;
  ParameterArena<S> arena_;
  Network network_;
  Halves halves_;
  Rows<S, input_dim> train_input_, replica_input_;
  typename Network::Workspace train_workspace_, replica_workspace_;
  Rows<S, input_dim> act_input_;
  typename Network::Workspace act_workspace_;
  Logits last_logits_;
  PredictedActions<NumActions> predictions_;
};

// The report's GCSL MLP: 400 → 300 hidden units.
template <class S, int ObsDim, int GoalDim, int NumActions>
using GcslMlpPolicy = MlpPolicy<S, ObsDim, GoalDim, NumActions, 400, 300>;

}  // namespace gcrl::nn
