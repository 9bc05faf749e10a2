// The report's transformer GCSL policies, one class for every variant
// (transformer_policy_config.hpp; facts: reference/gcsl_and_report_code.md §2.1–2.7):
//
//   goal token  g̃ = MLP_g(obs(s_k), goal)              (obs+goal → 400 → ReLU → 300 → ReLU → d)
//   states      e_j = Linear(obs(s_j)) + position(slot)  (no position by default)
//
// Sequence / Constrained (single-action decoding). Sequence b is laid out as
//   slot 0..k: the fused state tokens of s_0..s_k, slot k+1: g̃ (raw, not fused)
// (Constrained keeps only s_k: slot 0 = s_k, slot 1 = g̃). The report writes g̃ at the goal
// state's index t_g of the full 50-state sequence and hides every other token after s_k by
// key padding; with no positional encoding the encoder cannot tell the two layouts apart, so
// putting g̃ right after s_k and hiding the rest by length is the same function (with positions,
// slots number the visible tokens). Encoder and decoder see the same key mask; the decoder's
// target is one learned query token, whose output gives the logits of a_k.
//
// Full decoding: a causal pre-LN stack over
//   slot 0: g̃, slots 1..k+1: s_0..s_k, slots k+2..g+1: one query per action a_k..a_{g−1}
//   (a learned action token plus a learned offset embedding);
// each query's output gives the logits of its action; the loss averages all of them. Acting
// decodes the first query. FullLayout::GoalLast orders the slots as the reference code does,
//   slots 0..k: s_0..s_k, slots k+1..g: the queries, slot g+1: g̃,
// so the causal mask hides the goal from every query: the policy cannot depend on the goal,
// and MLP_g gets no gradient.
//
// Loss: cross-entropy, or with VicReg 10·CE + 10·variance + 1·covariance of the 64-d expander
// of the decoded tokens. Dropout (the blocks' and the gated fusion's) acts while training only:
// acting is deterministic. Acting keeps the episode's observations (up to MaxHistory; then the
// oldest drops out) and costs one forward pass over a fixed-size window, so it allocates
// nothing after the first step.
//
// Training sorts the batch by visible length into groups (of 32 by default), each run only as
// long as its longest sequence. With two threads the groups alternate between the policy and
// a replica over the same weights (its own gradients and dropout streams), each running MLP_g
// for its own groups, and the replica's gradients are summed in once: a two-thread run repeats
// itself exactly, but differs from a one-thread run in its dropout draws and rounding.
//
// Tensors: goal_mlp.{0,2,4}, state_embedding, positions (Learned), fusion.* (goal_fusion.hpp's
// names), transformer.encoder.*, transformer.decoder.* (torch's nn.Transformer names),
// query (Sequence: the decoder query; Full: the action token), action_offsets (Full),
// action_head, expander.{0,2,4} (VicReg).
#pragma once

#include <algorithm>
#include <memory>
#include <span>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "gcrl/core/action_mode.hpp"
#include "gcrl/core/categorical.hpp"
#include "gcrl/core/error.hpp"
#include "gcrl/core/goal_conditioned_batch.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/predicted_actions.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/attention_mask.hpp"
#include "gcrl/nn/batch_halves.hpp"
#include "gcrl/nn/concat_fusion.hpp"
#include "gcrl/nn/decoder_stack.hpp"
#include "gcrl/nn/embedding.hpp"
#include "gcrl/nn/encoder_stack.hpp"
#include "gcrl/nn/film.hpp"
#include "gcrl/nn/gated_fusion.hpp"
#include "gcrl/nn/goal_fusion.hpp"
#include "gcrl/nn/length_groups.hpp"
#include "gcrl/nn/linear.hpp"
#include "gcrl/nn/losses.hpp"
#include "gcrl/nn/mlp.hpp"
#include "gcrl/nn/positional_encoding.hpp"
#include "gcrl/nn/transformer_policy_config.hpp"
#include "gcrl/nn/vicreg.hpp"

namespace gcrl::nn {

namespace detail {
// A component a variant does not have: no parameters, never called.
struct Absent {
  static constexpr std::size_t arena_size = 0;
  struct Workspace {};
  template <class... A>
  explicit Absent(A&&...) {}
  void init_default(Rng&) {}
};

template <GoalMixing M, class S, int D, int Heads>
struct GoalMixingSelect;
template <class S, int D, int Heads>
struct GoalMixingSelect<GoalMixing::Base, S, D, Heads> {
  using type = NoFusion<S, D, D>;
};
template <class S, int D, int Heads>
struct GoalMixingSelect<GoalMixing::Concat, S, D, Heads> {
  using type = ConcatFusion<S, D, D>;
};
template <class S, int D, int Heads>
struct GoalMixingSelect<GoalMixing::Film, S, D, Heads> {
  using type = Film<S, D, D>;
};
template <class S, int D, int Heads>
struct GoalMixingSelect<GoalMixing::Gated, S, D, Heads> {
  using type = GatedFusion<S, D, Heads>;
};
}  // namespace detail

template <class S, class Env, class Config>
class TransformerPolicy {
 public:
  using Scalar = S;
  static constexpr int obs_dim = Env::obs_dim;
  static constexpr int goal_dim = Env::goal_dim;
  static constexpr int num_actions = Env::num_actions;
  using Blocks = typename Config::BlockSettings;
  static constexpr int d_model = Blocks::d_model;
  static constexpr Decoding decoding = Config::decoding;
  static constexpr bool full = decoding == Decoding::Full;
  static constexpr bool constrained = decoding == Decoding::Constrained;
  static constexpr bool goal_last = full && Config::full_layout == FullLayout::GoalLast;
  static constexpr bool vicreg = Config::vicreg;
  static constexpr bool needs_trajectories = !constrained;
  static constexpr int max_history = Config::max_history;
  // Slots of the acting window (and the position table): history plus goal (plus a query).
  static constexpr int max_slots = constrained ? 2 : max_history + (full ? 2 : 1);
  static_assert(!full || Config::goal_mixing == GoalMixing::Base, "full decoding has no goal mixing");

  using Batch = GoalConditionedBatch<S, obs_dim, goal_dim>;
  using Logits = RowVec<S, num_actions>;
  using GoalMlp = Mlp<S, ReLU, obs_dim + goal_dim, Config::goal_mlp_hidden1, Config::goal_mlp_hidden2, d_model>;
  using StateEmbedding = Linear<S, obs_dim, d_model>;
  using Positions = PositionalEncoding<Config::positional, S, max_slots, d_model>;
  using Fusion = typename detail::GoalMixingSelect<Config::goal_mixing, S, d_model, Blocks::heads>::type;
  using Encoder = TransformerEncoder<S, Blocks>;
  using Decoder = std::conditional_t<full, detail::Absent, TransformerDecoder<S, Blocks>>;
  using Query = Embedding<S, 1, d_model>;
  using ActionOffsets = std::conditional_t<full, Embedding<S, max_history, d_model>, detail::Absent>;
  using Head = Linear<S, d_model, num_actions>;
  using Expander = std::conditional_t<vicreg, VicRegExpander<S, d_model>, detail::Absent>;
  static constexpr int expander_dim = 64;
  static_assert(GoalFusion<Fusion>);

  static constexpr std::size_t arena_size = GoalMlp::arena_size + StateEmbedding::arena_size + Positions::arena_size +
                                            Fusion::arena_size + Encoder::arena_size + Decoder::arena_size +
                                            Query::arena_size + ActionOffsets::arena_size + Head::arena_size +
                                            Expander::arena_size;

  // What one group of sequences keeps between its forward and its backward (training uses one
  // per length group, acting its own).
  struct Workspace {
    int batch = 0;
    int slots = 0;                              // T: slots per sequence
    Rows<S, d_model> goal_token;                // B × D: MLP_g's output for these sequences
    Rows<S, obs_dim> states;                    // (B·T) × obs: s_j at its slot, zero elsewhere
    Rows<S, d_model> embedded;                  // (B·T) × D: state embeddings with positions
    typename Fusion::Workspace fusion;
    Rows<S, d_model> tokens;                    // (B·T) × D: the encoder's input
    std::vector<int> lengths;                   // B: visible slots per sequence
    std::vector<int> goal_slot;                 // B
    std::vector<int> decoded_rows;              // N: rows of `tokens` decoded (Full)
    std::vector<int> decoded_offsets;           // N: their action offsets (Full)
    std::vector<int> targets;                   // N: their target actions
    typename Encoder::Workspace encoder;
    Rows<S, d_model> queries;                   // B × D (Sequence: the decoder's target)
    typename Decoder::Workspace decoder;
    Rows<S, d_model> decoded;                   // N × D: the decoded tokens
    Rows<S, num_actions> logits;                // acting: 1 × A
    Rows<S, d_model> d_decoded, d_queries, d_memory, d_embedded, d_goal_token, d_goal_fusion;
  };

  // MLP_g over a whole batch, or with two threads over one part's groups (one product for
  // many groups: its 400 × 300 weights dominate).
  struct GoalWorkspace {
    Rows<S, obs_dim + goal_dim> input;          // (obs + goal) per row: its groups' rows, in order
    typename GoalMlp::Workspace mlp;
    Rows<S, d_model> d_goal_token;              // one row per input row
  };

  // The batch-level part of a training step: every group's decoded tokens, the head and losses.
  struct LossWorkspace {
    Rows<S, d_model> decoded;                   // N × D, the groups' rows one after another
    std::vector<int> targets;
    Rows<S, num_actions> logits;
    typename Expander::Workspace expander;
    VicRegWorkspace<S, expander_dim> vicreg;
    Rows<S, expander_dim> d_expanded;
    Rows<S, num_actions> d_logits;
    Rows<S, d_model> d_decoded, d_head;
  };

  // Training sorts the batch by visible length and runs groups of this many sequences, each as
  // long as its longest: the hidden tail of a short sequence is then never computed. Exact for
  // any size (the tests compare); 1 group of B is the plain padded batch.
  static constexpr int default_group_size = 32;
  void set_group_size(int size) { group_size_ = std::max(1, size); }

  explicit TransformerPolicy(Rng& rng) : TransformerPolicy(ParameterArena<S>(arena_size), rng, true) {}
  TransformerPolicy(const TransformerPolicy&) = delete;
  TransformerPolicy& operator=(const TransformerPolicy&) = delete;

 private:
  // On `arena` (moved in: the layers then point into the member); `initialise` draws the
  // weights, which a replica over shared weights must not.
  TransformerPolicy(ParameterArena<S> arena, Rng& rng, bool initialise)
      : arena_(std::move(arena)),
        goal_mlp(arena_, "goal_mlp"),
        state_embedding(arena_, "state_embedding"),
        positions(arena_, "positions"),
        fusion(make_fusion(arena_, rng)),
        encoder(arena_, "transformer.encoder", rng),
        decoder(arena_, "transformer.decoder", rng),
        query(arena_, "query"),
        action_offsets(arena_, "action_offsets"),
        action_head(arena_, "action_head"),
        expander(arena_, "expander") {
    if (!initialise) return;
    goal_mlp.init_default(rng);
    state_embedding.init_default(rng);
    positions.init_default(rng);
    fusion.init_default(rng);
    encoder.init_default(rng);
    if constexpr (!full) decoder.init_default(rng);
    query.init_default(rng);
    action_offsets.init_default(rng);
    action_head.init_default(rng);
    expander.init_default(rng);
  }

 public:
  ParameterArena<S>& parameters() { return arena_; }
  const ParameterArena<S>& parameters() const { return arena_; }

  // Every dropout stream, in a fixed order (checkpoints keep them for an exact resume).
  template <class F>
  void for_each_rng(F&& f) {
    if constexpr (requires { fusion.dropout_rng(); }) f(fusion.dropout_rng());
    encoder.for_each_rng(f);
    if constexpr (!full) decoder.for_each_rng(f);
  }

  // Mean loss of the batch (see the header); adds its gradient to the arena's.
  S accumulate_gradients(const Batch& batch) {
    const int size = batch.size();
    if constexpr (needs_trajectories) {
      if (batch.horizon < 2 || batch.horizon > max_history)
        throw Error("transformer policy: trajectories of " + std::to_string(batch.horizon) +
                    " states, the policy keeps at most " + std::to_string(max_history));
    }
    // Visible slots of each sequence.
    visible_.resize(std::size_t(size));
    for (int b = 0; b < size; ++b) {
      if constexpr (needs_trajectories) {
        const int k = batch.current_index[std::size_t(b)], g = batch.goal_index[std::size_t(b)];
        if (k < 0 || k >= g || g >= batch.horizon)
          throw Error("transformer policy: sample " + std::to_string(b) + " has t_s = " + std::to_string(k) +
                      ", t_g = " + std::to_string(g) + "; they need 0 <= t_s < t_g < " +
                      std::to_string(batch.horizon));
      }
      visible_[std::size_t(b)] = constrained ? 2
                                 : full      ? batch.goal_index[std::size_t(b)] + 2
                                             : batch.current_index[std::size_t(b)] + 2;
    }
    length_groups_.assign(visible_, group_size_);
    const int groups = length_groups_.groups();
    if (int(train_.size()) < groups) train_.resize(std::size_t(groups));

    set_training(true);
    // With two threads the groups alternate between this policy (part 0, on the caller) and
    // the replica (part 1, on the worker), and each part runs MLP_g over its own groups' rows,
    // so a group's activations stay on one core.
    const bool two_threads = pool_threads() >= 2 && groups >= 2;
    const int parts = two_threads ? 2 : 1;
    if (two_threads) prepare_replica();
    auto model_of = [&](int part) -> TransformerPolicy& { return part == 0 ? *this : *replica_; };
    auto group_count = [&](int group) { return length_groups_.size(group); };
    // Group `group`'s sequences into its workspace, and its forward through `model`.
    auto forward_group = [&](TransformerPolicy& model, int group, const auto& goal_tokens) {
      auto& ws = train_[std::size_t(group)];
      const auto members = length_groups_.members(group);
      begin(ws, int(members.size()), length_groups_.longest(group));
      ws.goal_token = goal_tokens;
      for (int i = 0; i < int(members.size()); ++i) {
        const int b = members[std::size_t(i)];
        if constexpr (constrained) {
          place_sequence(ws, i, batch.observations, b, 1, 1, &batch.actions[std::size_t(b)]);
        } else {
          const int k = batch.current_index[std::size_t(b)];
          const int g = batch.goal_index[std::size_t(b)];
          const int* targets = full ? &batch.trajectory_actions[std::size_t(b * batch.horizon + k)]
                                    : &batch.actions[std::size_t(b)];
          place_sequence(ws, i, batch.trajectories, b * batch.horizon, k + 1, full ? g - k : 1, targets);
        }
      }
      model.forward(ws);
    };
    auto forward_part = [&](int part) {
      TransformerPolicy& model = model_of(part);
      auto& goal = model.train_goal_;
      int rows = 0;
      for (int group = part; group < groups; group += parts) rows += group_count(group);
      goal.input.resize(rows, obs_dim + goal_dim);
      for (int group = part, row = 0; group < groups; group += parts) {
        for (int i = 0; i < group_count(group); ++i, ++row) {
          const int b = length_groups_.members(group)[std::size_t(i)];
          goal.input.row(row).template head<obs_dim>() = batch.observations.row(b);
          goal.input.row(row).template tail<goal_dim>() = batch.goals.row(b);
        }
      }
      const auto& goal_tokens = model.goal_mlp.forward(goal.input, goal.mlp);
      for (int group = part, row = 0; group < groups; group += parts) {
        forward_group(model, group, goal_tokens.middleRows(row, group_count(group)));
        row += group_count(group);
      }
    };
    if (two_threads) {
      on_two_cores(replica_->arena_, [&](int part) noexcept { forward_part(part); });
    } else {
      forward_part(0);
    }
    auto& loss = loss_;
    loss.targets.clear();
    int decoded = 0;
    group_rows_.resize(std::size_t(groups));
    for (int group = 0; group < groups; ++group) {
      const auto& ws = train_[std::size_t(group)];
      loss.targets.insert(loss.targets.end(), ws.targets.begin(), ws.targets.end());
      group_rows_[std::size_t(group)] = decoded;
      decoded += int(ws.decoded.rows());
    }
    loss.decoded.resize(decoded, d_model);
    for (int group = 0, row = 0; group < groups; ++group) {
      const auto& part = train_[std::size_t(group)].decoded;
      loss.decoded.middleRows(row, part.rows()) = part;
      row += int(part.rows());
    }
    const S value = loss_and_gradient(loss);
    auto backward_part = [&](int part) {
      TransformerPolicy& model = model_of(part);
      auto& goal = model.train_goal_;
      goal.d_goal_token.resize(goal.input.rows(), d_model);
      for (int group = part, row = 0; group < groups; group += parts) {
        auto& ws = train_[std::size_t(group)];
        ws.d_decoded = loss.d_decoded.middleRows(group_rows_[std::size_t(group)], ws.decoded.rows());
        model.backward(ws);
        goal.d_goal_token.middleRows(row, ws.batch) = ws.d_goal_token;
        row += ws.batch;
      }
      model.goal_mlp.backward(goal.input, goal.d_goal_token, goal.mlp, nullptr);
    };
    if (two_threads) {
      auto on_core = [&](int part, int) noexcept { backward_part(part); };
      parallel_for(2, on_core);
      add_gradients(arena_, replica_->arena_);
    } else {
      backward_part(0);
    }
    return value;
  }

  void reset_episode() { history_count_ = 0; }

  // Logits of the action at the current observation, the episode's earlier observations (since
  // reset_episode) as context; appends the observation to the history.
  template <class ObsVec, class GoalVec>
  const Logits& logits(const ObsVec& observation, const GoalVec& goal) {
    if (history_count_ == max_history) {  // drop the oldest
      for (int r = 0; r + 1 < max_history; ++r) history_.row(r) = history_.row(r + 1);
      --history_count_;
    }
    history_.resize(max_history, obs_dim);  // once
    for (int i = 0; i < obs_dim; ++i) history_(history_count_, i) = S(observation[i]);
    ++history_count_;
    act_goal_.input.resize(1, obs_dim + goal_dim);
    for (int i = 0; i < obs_dim; ++i) act_goal_.input(0, i) = history_(history_count_ - 1, i);
    return logits_with_goal(goal);
  }

  // The last logits() call's observation and history toward another goal; the history stays
  // as it is (the goal-sensitivity check of evaluate.hpp).
  template <class GoalVec>
  const Logits& logits_with_goal(const GoalVec& goal) {
    if (history_count_ == 0) throw Error("logits_with_goal needs a logits() call of this episode first");
    auto& ws = act_;
    begin(ws, 1, max_slots);
    for (int i = 0; i < goal_dim; ++i) act_goal_.input(0, obs_dim + i) = S(goal[i]);
    ws.goal_token = goal_mlp.forward(act_goal_.input, act_goal_.mlp);
    if constexpr (constrained)
      place_sequence(ws, 0, history_, history_count_ - 1, 1, 1, nullptr);
    else
      place_sequence(ws, 0, history_, 0, history_count_, 1, nullptr);
    set_training(false);
    forward(ws);
    action_head.forward(ws.decoded, ws.logits);
    last_logits_ = ws.logits.row(0);
    return last_logits_;
  }

  template <class ObsVec, class GoalVec>
  int act(const ObsVec& observation, const GoalVec& goal, ActionMode mode, Rng& rng) {
    return select_action(logits(observation, goal), mode, rng);
  }

  // What the last accumulate_gradients predicted for its batch's decoded rows (every action
  // of each sample's stretch with full decoding, one action per sample otherwise).
  const PredictedActions<num_actions>& batch_predictions() const { return predictions_; }

  // The last training forward's decoded tokens (N × D): what VICReg regularises.
  // (in the order of the length groups).
  const Rows<S, d_model>& decoded_tokens() const { return loss_.decoded; }

  void set_training(bool training) {
    if constexpr (requires { fusion.set_training(training); }) fusion.set_training(training);
    encoder.set_training(training);
    if constexpr (!full) decoder.set_training(training);
  }

 private:
  ParameterArena<S> arena_;

 public:
  GoalMlp goal_mlp;
  StateEmbedding state_embedding;
  Positions positions;
  Fusion fusion;
  Encoder encoder;
  Decoder decoder;
  Query query;
  ActionOffsets action_offsets;
  Head action_head;
  Expander expander;

 private:
  static Fusion make_fusion(ParameterArena<S>& arena, Rng& rng) {
    if constexpr (std::is_constructible_v<Fusion, ParameterArena<S>&, const std::string&, double, Rng>)
      return Fusion(arena, "fusion", Blocks::dropout, rng.split());
    else
      return Fusion(arena, "fusion");
  }

  // Two threads: the length groups alternate between this policy and a replica over the same
  // weights (batch_halves.hpp's scheme), which has gradients and dropout streams of its own.
  // Its streams are drawn afresh from this policy's at every step, so a checkpoint of this
  // policy's streams resumes a two-thread run exactly. Built at the first two-thread step.
  void prepare_replica() {
    if (!replica_) {
      Rng unused(0);  // the streams it seeds are replaced below
      replica_.reset(new TransformerPolicy(ParameterArena<S>(arena_, typename ParameterArena<S>::SharedValues{}),
                                           unused, false));
      for_each_rng([&](Rng& stream) { replica_streams_.push_back({&stream, nullptr}); });
      std::size_t i = 0;
      replica_->for_each_rng([&](Rng& stream) { replica_streams_[i++].second = &stream; });
    }
    for (auto& [own, replica] : replica_streams_) *replica = own->split();
    replica_->set_training(true);
  }

  // Sizes the workspace for `batch` sequences of `slots` and clears the per-sequence lists.
  static void begin(Workspace& ws, int batch, int slots) {
    ws.batch = batch;
    ws.slots = slots;
    ws.states.setZero(Eigen::Index(batch) * slots, obs_dim);
    ws.lengths.resize(std::size_t(batch));
    ws.goal_slot.resize(std::size_t(batch));
    ws.decoded_rows.clear();
    ws.decoded_offsets.clear();
    ws.targets.clear();
  }

  // Sequence b: `count` states from rows first.. of `source` at their slots, the goal slot,
  // and `decode` decoded positions with their target actions (null when acting).
  static void place_sequence(Workspace& ws, int b, const Rows<S, obs_dim>& source, int first, int count, int decode,
                             const int* targets) {
    const int base = b * ws.slots;
    const int state_slot = full && !goal_last ? 1 : 0;
    for (int j = 0; j < count; ++j) ws.states.row(base + state_slot + j) = source.row(first + j);
    if constexpr (full) {
      ws.goal_slot[std::size_t(b)] = goal_last ? count + decode : 0;
      ws.lengths[std::size_t(b)] = 1 + count + decode;
      for (int j = 0; j < decode; ++j) {
        ws.decoded_rows.push_back(base + state_slot + count + j);
        ws.decoded_offsets.push_back(j);
        ws.targets.push_back(targets ? targets[j] : 0);
      }
    } else {
      ws.goal_slot[std::size_t(b)] = count;
      ws.lengths[std::size_t(b)] = count + 1;
      ws.targets.push_back(targets ? targets[0] : 0);
    }
  }

  AttentionMask mask(const Workspace& ws) const {
    return AttentionMask{.causal = full, .key_lengths = std::span<const int>(ws.lengths)};
  }

  void forward(Workspace& ws) {
    const int batch = ws.batch, slots = ws.slots;
    const auto& goal_token = ws.goal_token;
    state_embedding.forward(ws.states, ws.embedded);
    positions.forward(ws.embedded, batch);
    fusion.forward(ws.embedded, goal_token, batch, slots, ws.tokens, ws.fusion);
    for (int b = 0; b < batch; ++b) ws.tokens.row(b * slots + ws.goal_slot[std::size_t(b)]) = goal_token.row(b);
    if constexpr (full) {
      for (std::size_t n = 0; n < ws.decoded_rows.size(); ++n)
        ws.tokens.row(ws.decoded_rows[n]) = query.weight.row(0) + action_offsets.weight.row(ws.decoded_offsets[n]);
      const auto& out = encoder.forward(ws.tokens, batch, mask(ws), ws.encoder);
      ws.decoded.resize(Eigen::Index(ws.decoded_rows.size()), d_model);
      for (std::size_t n = 0; n < ws.decoded_rows.size(); ++n) ws.decoded.row(Eigen::Index(n)) = out.row(ws.decoded_rows[n]);
    } else {
      const auto& memory = encoder.forward(ws.tokens, batch, mask(ws), ws.encoder);
      ws.queries.resize(batch, d_model);
      for (int b = 0; b < batch; ++b) ws.queries.row(b) = query.weight.row(0);
      ws.decoded = decoder.forward(ws.queries, memory, batch, AttentionMask{}, mask(ws), ws.decoder);
    }
  }

  // The head and the losses over all decoded tokens; leaves dLoss/d decoded in ws.d_decoded.
  S loss_and_gradient(LossWorkspace& ws) {
    action_head.forward(ws.decoded, ws.logits);
    predictions_.clear();
    predictions_.add(ws.logits);
    S loss = softmax_cross_entropy<S, num_actions>(ws.logits, ws.targets, ws.d_logits);
    if constexpr (vicreg) {
      constexpr double ce_weight = 10.0;  // the report's λ (μ = 10, ν = 1 are VicRegConfig's defaults)
      ws.d_logits *= S(ce_weight);
      const auto& z = expander.forward(ws.decoded, ws.expander);
      const auto terms = vicreg_loss(z, ws.vicreg, ws.d_expanded);
      loss = S(ce_weight) * loss + terms.total;
      expander.backward(ws.decoded, ws.d_expanded, ws.expander, &ws.d_head);
      action_head.backward(ws.decoded, ws.d_logits, &ws.d_decoded);
      ws.d_decoded += ws.d_head;
    } else {
      action_head.backward(ws.decoded, ws.d_logits, &ws.d_decoded);
    }
    return loss;
  }

  // After forward(ws), with dLoss/d decoded in ws.d_decoded: every parameter gradient but
  // MLP_g's, whose output gradient it leaves in ws.d_goal_token.
  void backward(Workspace& ws) {
    const int batch = ws.batch, slots = ws.slots;
    // Back through the transformer to the encoder's input tokens (into d_memory).
    if constexpr (full) {
      ws.d_memory.setZero(Eigen::Index(batch) * slots, d_model);
      for (std::size_t n = 0; n < ws.decoded_rows.size(); ++n) ws.d_memory.row(ws.decoded_rows[n]) = ws.d_decoded.row(Eigen::Index(n));
      encoder.backward(ws.tokens, ws.d_memory, ws.encoder, &ws.d_memory);
      for (std::size_t n = 0; n < ws.decoded_rows.size(); ++n) {
        const auto row = ws.d_memory.row(ws.decoded_rows[n]);
        query.weight_grad.row(0) += row;
        action_offsets.weight_grad.row(ws.decoded_offsets[n]) += row;
        ws.d_memory.row(ws.decoded_rows[n]).setZero();
      }
    } else {
      decoder.backward(ws.queries, ws.encoder.output, ws.d_decoded, ws.decoder, &ws.d_queries, &ws.d_memory);
      query.weight_grad.row(0) += ws.d_queries.colwise().sum();
      encoder.backward(ws.tokens, ws.d_memory, ws.encoder, &ws.d_memory);
    }

    // The goal slots carry the raw goal token; the other slots go back through the fusion.
    ws.d_goal_token.resize(batch, d_model);
    for (int b = 0; b < batch; ++b) {
      const int row = b * slots + ws.goal_slot[std::size_t(b)];
      ws.d_goal_token.row(b) = ws.d_memory.row(row);
      ws.d_memory.row(row).setZero();
    }
    fusion.backward(ws.embedded, ws.goal_token, ws.d_memory, ws.fusion, &ws.d_embedded, &ws.d_goal_fusion);
    ws.d_goal_token += ws.d_goal_fusion;
    positions.backward(ws.d_embedded, batch);
    state_embedding.backward(ws.states, ws.d_embedded, nullptr);
  }

  std::vector<Workspace> train_;  // one per length group
  GoalWorkspace train_goal_;
  LossWorkspace loss_;
  PredictedActions<num_actions> predictions_;
  std::vector<int> visible_;
  LengthGroups length_groups_;
  std::vector<int> group_rows_;  // each group's first row in the loss workspace
  int group_size_ = default_group_size;
  std::unique_ptr<TransformerPolicy> replica_;
  std::vector<std::pair<Rng*, Rng*>> replica_streams_;  // (this policy's, the replica's)
  Workspace act_;
  GoalWorkspace act_goal_;
  Rows<S, obs_dim> history_;
  int history_count_ = 0;
  Logits last_logits_;
};

}  // namespace gcrl::nn
