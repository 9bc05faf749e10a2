// The report's S-size GCSL model (§2.2: d_model 8, 2 encoder + 2 decoder layers, ff 32, 1 head,
// dropout 0.1; lunar's obs 8, goal 5, 4 actions) as bench_transformer's s_gcsl_encdec_train
// trains it, the twin of scripts/torch_transformer_bench: 50 state tokens and a goal token
// (T = 51), the hindsight key-padding mask (s_0..s_t1 and the goal slot visible) for src and
// memory, one learned decoder query → Linear → logits, cross-entropy.
//
// Two ways to run a step, with the same loss and gradients (tests/nn/test_length_groups.cpp):
//   padded   every sequence at its 51 positions, the hidden ones masked (what nn.Transformer
//            computes);
//   grouped  the sequences sorted by visible length into groups (nn::LengthGroups), each run
//            only as long as its longest, its goal token right after its last visible state.
//            Hidden positions are never keys (the same mask hides them from the encoder and the
//            decoder's memory) and carry no loss, and with no positional encoding the slot of
//            the goal token changes nothing, so what the step skips cannot change its result.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "batch_halves_of.hpp"
#include "gcrl/core/error.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/attention_mask.hpp"
#include "gcrl/nn/decoder_stack.hpp"
#include "gcrl/nn/embedding.hpp"
#include "gcrl/nn/encoder_stack.hpp"
#include "gcrl/nn/length_groups.hpp"
#include "gcrl/nn/linear.hpp"
#include "gcrl/nn/losses.hpp"

namespace gcrl::bench {

// The model's shapes, and its batch (one type for the padded and the grouped step).
struct GcslEncoderDecoderShape {
  static constexpr int d = 8, ff = 32, obs = 8, goal = 5, actions = 4, states = 50, length = states + 1;
};

template <class S>
struct GcslEncoderDecoderBatch {
  using Shape = GcslEncoderDecoderShape;
  Rows<S, Shape::obs> states;         // B·50 rows
  Rows<S, Shape::goal> goals;         // B rows
  std::vector<std::uint8_t> padding;  // B × 51: hidden = 1
  std::vector<int> actions;
};

// GroupSize: sequences per length group; 0 runs the padded step.
template <class S, int GroupSize = 0, double Dropout = 0.1>
struct GcslEncoderDecoder : GcslEncoderDecoderShape {
  static_assert(GroupSize >= 0);
  using Batch = GcslEncoderDecoderBatch<S>;
  using Config = nn::TransformerConfig<d, 1, ff, nn::ReLU, 2, Dropout>;
  using Encoder = nn::TransformerEncoder<S, Config>;
  using Decoder = nn::TransformerDecoder<S, Config>;
  static constexpr std::size_t arena_size = nn::Linear<S, obs, d>::arena_size + nn::Linear<S, goal, d>::arena_size +
                                            nn::Embedding<S, 1, d>::arena_size + Encoder::arena_size +
                                            Decoder::arena_size + nn::Linear<S, d, actions>::arena_size;
  GcslEncoderDecoder(ParameterArena<S>& arena_, Rng& rng, bool initialise = true)
      : arena(arena_), embed_state(arena, "embed_state"), embed_goal(arena, "embed_goal"),
        query(arena, "query"), encoder(arena, "transformer.encoder", rng), decoder(arena, "transformer.decoder", rng),
        head(arena, "head") {
    if (!initialise) return;
    embed_state.init_default(rng);
    embed_goal.init_default(rng);
    query.init_default(rng);
    encoder.init_default(rng);
    decoder.init_default(rng);
    head.init_default(rng);
  }
  static std::array<Batch, 2> split(const Batch& batch) {
    const int half = int(batch.goals.rows()) / 2;
    auto part = [&](int p) {
      return Batch{half_rows(batch.states, p, half, states), half_rows(batch.goals, p, half),
                   half_of(batch.padding, p, half, length), half_of(batch.actions, p, half)};
    };
    return {part(0), part(1)};
  }

  // Mean CE times `share`; the gradients accumulate in the arena.
  S step(const Batch& batch, S share = 1) {
    if constexpr (GroupSize > 0)
      return grouped_step(batch, share);
    else
      return padded_step(batch, share);
  }

  // torch_bench's rules: matrix products only, attention dense, training = 3 × forward (of the
  // padded batch, for both steps: the grouped one does the same work's result with fewer flops).
  static double train_flops(double b) {
    const double t = length;
    const double encoder_layer = 2 * b * t * d * (3 * d + d + 2 * ff) + 4 * b * t * t * d;
    const double decoder_layer = 2 * b * d * (3 * d + d) + 4 * b * d       // self-attention, one query
                                 + 2 * b * d * (2 * d) + 2 * b * t * d * (2 * d) + 4 * b * t * d  // cross
                                 + 2 * b * d * (2 * ff);
    return 3 * (2 * b * states * obs * d + 2 * b * goal * d + 2 * encoder_layer + 2 * decoder_layer +
                2 * b * d * actions);
  }

  ParameterArena<S>& arena;
  nn::Linear<S, obs, d> embed_state;
  nn::Linear<S, goal, d> embed_goal;
  nn::Embedding<S, 1, d> query;
  Encoder encoder;
  Decoder decoder;
  nn::Linear<S, d, actions> head;

 private:
  S padded_step(const Batch& batch, S share) {
    const int b = int(batch.goals.rows());
    embed_state.forward(batch.states, state_tokens);
    embed_goal.forward(batch.goals, goal_tokens);
    tokens.resize(b * length, d);
    for (int r = 0; r < b; ++r) {
      tokens.middleRows(r * length, states) = state_tokens.middleRows(r * states, states);
      tokens.row(r * length + states) = goal_tokens.row(r);
    }
    zeros.assign(std::size_t(b), 0);
    query.forward(zeros, queries);
    const nn::AttentionMask mask{.key_padding = batch.padding};
    const auto& memory = encoder.forward(tokens, b, mask, encoder_ws);
    const auto& decoded = decoder.forward(queries, memory, b, {}, mask, decoder_ws);
    head.forward(decoded, logits);
    const S loss = share * nn::softmax_cross_entropy<S, actions>(logits, batch.actions, dlogits);
    dlogits *= share;
    head.backward(decoded, dlogits, &dqueries);
    decoder.backward(queries, memory, dqueries, decoder_ws, &dqueries, &dmemory);
    query.backward(zeros, dqueries);
    encoder.backward(tokens, dmemory, encoder_ws, &dmemory);
    for (int r = 0; r < b; ++r) {
      state_tokens.middleRows(r * states, states) = dmemory.middleRows(r * length, states);
      goal_tokens.row(r) = dmemory.row(r * length + states);
    }
    embed_state.backward(batch.states, state_tokens, nullptr);
    embed_goal.backward(batch.goals, goal_tokens, nullptr);
    return loss;
  }

  // What one length group keeps between its forward and its backward.
  struct Group {
    int slots = 0;
    Rows<S, obs> states;    // (count·slots) × obs: s_0..s_t1 at slots 0..t1, zero elsewhere
    Rows<S, d> tokens;      // the encoder's input: embedded states, the goal token at slot t1 + 1
    std::vector<int> lengths;  // visible slots per sequence (keys at or past them hidden)
    Rows<S, d> queries, d_queries, d_memory;
    typename Encoder::Workspace encoder;
    typename Decoder::Workspace decoder;
    int count() const { return int(lengths.size()); }
  };

  // Visible states of sequence r: the hindsight mask must show a prefix s_0..s_t1 and the goal.
  static int visible_states(const Batch& batch, int r) {
    const std::uint8_t* row = batch.padding.data() + std::size_t(r) * length;
    int count = 0;
    while (count < states && row[count] == 0) ++count;
    for (int t = count; t < states; ++t)
      if (row[t] == 0) throw Error("grouped step: sequence " + std::to_string(r) + " shows s_" + std::to_string(t) +
                                   " after a hidden state (it needs a hindsight prefix)");
    if (count == 0 || row[states] != 0)
      throw Error("grouped step: sequence " + std::to_string(r) + " needs s_0 and the goal visible");
    return count;
  }

  S grouped_step(const Batch& batch, S share) {
    const int b = int(batch.goals.rows());
    visible.resize(std::size_t(b));
    for (int r = 0; r < b; ++r) visible[std::size_t(r)] = visible_states(batch, r) + 1;
    length_groups.assign(visible, GroupSize);
    const int count = length_groups.groups();
    if (int(groups.size()) < count) groups.resize(std::size_t(count));
    embed_goal.forward(batch.goals, goal_tokens);
    targets.clear();
    decoded_all.resize(b, d);
    for (int g = 0, row = 0; g < count; ++g) {
      Group& group = groups[std::size_t(g)];
      const auto members = length_groups.members(g);
      group.lengths.resize(members.size());
      group.slots = length_groups.longest(g);
      group.states.setZero(Eigen::Index(group.count()) * group.slots, obs);
      for (int i = 0; i < group.count(); ++i) {
        const int r = members[std::size_t(i)], shown = visible[std::size_t(r)] - 1;
        group.states.middleRows(i * group.slots, shown) = batch.states.middleRows(r * states, shown);
        group.lengths[std::size_t(i)] = shown + 1;
        targets.push_back(batch.actions[std::size_t(r)]);
      }
      embed_state.forward(group.states, group.tokens);
      for (int i = 0; i < group.count(); ++i)
        group.tokens.row(i * group.slots + group.lengths[std::size_t(i)] - 1) = goal_tokens.row(members[std::size_t(i)]);
      zeros.assign(std::size_t(group.count()), 0);
      query.forward(zeros, group.queries);
      const nn::AttentionMask mask{.key_lengths = group.lengths};
      const auto& memory = encoder.forward(group.tokens, group.count(), mask, group.encoder);
      decoded_all.middleRows(row, group.count()) = decoder.forward(group.queries, memory, group.count(), {}, mask, group.decoder);
      row += group.count();
    }
    head.forward(decoded_all, logits);
    const S loss = share * nn::softmax_cross_entropy<S, actions>(logits, targets, dlogits);
    dlogits *= share;
    head.backward(decoded_all, dlogits, &dqueries);
    d_goal_tokens.resize(b, d);
    for (int g = 0, row = 0; g < count; ++g) {
      Group& group = groups[std::size_t(g)];
      const auto members = length_groups.members(g);
      const auto& memory = group.encoder.output;
      group.d_queries = dqueries.middleRows(row, group.count());
      row += group.count();
      decoder.backward(group.queries, memory, group.d_queries, group.decoder, &group.d_queries, &group.d_memory);
      zeros.assign(std::size_t(group.count()), 0);
      query.backward(zeros, group.d_queries);
      encoder.backward(group.tokens, group.d_memory, group.encoder, &group.d_memory);
      for (int i = 0; i < group.count(); ++i) {
        auto goal_row = group.d_memory.row(i * group.slots + group.lengths[std::size_t(i)] - 1);
        d_goal_tokens.row(members[std::size_t(i)]) = goal_row;
        goal_row.setZero();
      }
      embed_state.backward(group.states, group.d_memory, nullptr);
    }
    embed_goal.backward(batch.goals, d_goal_tokens, nullptr);
    return loss;
  }

  typename Encoder::Workspace encoder_ws;
  typename Decoder::Workspace decoder_ws;
  std::vector<int> zeros, visible, targets;
  nn::LengthGroups length_groups;
  std::vector<Group> groups;
  Rows<S, d> state_tokens, goal_tokens, d_goal_tokens, tokens, queries, dqueries, dmemory, decoded_all;
  Rows<S, actions> logits, dlogits;
};

}  // namespace gcrl::bench
