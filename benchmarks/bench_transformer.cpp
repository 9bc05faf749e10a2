// Transformer training steps (forward, loss, backward, Adam), each the same model and batch
// as its PyTorch twin, so scripts/torch_transformer_bench and ../shared/anchors/torch_bench.py
// can be put side by side:
//   b_dt_train       torch_bench.py workload b: the Decision Transformer's GPT (d128, 3 blocks,
//                    1 or 4 heads, T = 60 tokens = 20 × (return, state, action), batch 64),
//                    timestep embedding, embedding LayerNorm, tanh action head on every token, MSE
//   c_gcsl_tf_train  workload c: the 'constrained' GCSL transformer (d128, 3 GPT blocks, T = 2
//                    tokens = state, goal, batch 256), CE on the last token's logits
//   s_gcsl_encdec_train  the report's S-size model (§2.2: d_model 8, 2 encoder + 2 decoder layers,
//                    ff 32, 1 head, dropout 0.1; lunar's obs 8, goal 5, 4 actions): 50 state tokens
//                    and a goal token (T = 51), the hindsight key-padding mask for src and memory, one
//                    learned decoder query → Linear → logits, CE; batch 256 (gcsl_encoder_decoder.hpp)
//   s_gcsl_encdec_train_grouped  the same model, loss and gradients, run by length groups of 16
//                    sequences, each only as long as its longest (its flop count is the padded one's)
// GFLOP/s counts matrix-product flops as torch_bench.py does (training = 3 × forward, attention
// dense); the S-size count follows the same rules. Arg: threads (2: by halves of the batch,
// nn::BatchHalves).
#include <benchmark/benchmark.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <vector>

#include "batch_halves_of.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/batch_halves.hpp"
#include "gcrl/nn/decoder_stack.hpp"
#include "gcrl/nn/embedding.hpp"
#include "gcrl/nn/encoder_stack.hpp"
#include "gcrl/nn/gpt_stack.hpp"
#include "gcrl/nn/layer_norm.hpp"
#include "gcrl/nn/linear.hpp"
#include "gcrl/nn/losses.hpp"
#include "gcsl_encoder_decoder.hpp"

namespace {

using namespace gcrl;
using bench::half_of;
using bench::half_rows;
using S = float;
constexpr int pool = 16;  // distinct batches, cycled, as torch_bench does

template <int D>
void fill_normal(Rows<S, D>& m, Rng& rng) {
  for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] = S(rng.normal());
}

double block_forward_flops(double batch, double length, double d, double layers) {
  return layers * (2 * batch * length * d * (3 * d + d + 4 * d + 4 * d) + 4 * batch * length * length * d);
}

// The timed loop of every workload: zero the gradients, one step, Adam. With two threads the
// step runs by halves of the batch (nn::BatchHalves: a replica over the same weights).
template <class Model>
void train_loop(benchmark::State& state, Rng& rng, const std::vector<typename Model::Batch>& batches, double flops) {
  const int threads = int(state.range(0));
  nn::set_num_threads(threads);
  ParameterArena<S> arena(Model::arena_size);
  Model model(arena, rng);
  std::optional<nn::BatchHalves<S, Model>> halves;
  std::vector<std::array<typename Model::Batch, 2>> parts;
  if (threads >= 2) {
    halves.emplace(arena, rng, false);
    for (const auto& batch : batches) parts.push_back(Model::split(batch));
  }
  nn::Adam<S> adam(arena, {1e-4, 0.9, 0.999, 1e-8, 0.0});
  auto step = [&](std::size_t i) {
    arena.zero_grad();
    S loss = 0;
    if (halves) {
      S losses[2];
      halves->run(arena, model, [&](int part, Model& m) noexcept { losses[part] = m.step(parts[i][std::size_t(part)], S(0.5)); });
      loss = losses[0] + losses[1];
    } else {
      loss = model.step(batches[i]);
    }
    adam.step(arena);
    return loss;
  };
  std::size_t next = 0;
  for (int i = 0; i < 3; ++i) step(next++ % batches.size());  // warm-up: workspaces are sized and first touched
  for (auto _ : state) benchmark::DoNotOptimize(step(next++ % batches.size()));
  state.counters["GFLOP/s"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["params"] = double(arena.parameter_count());
  nn::set_num_threads(1);
}

// ------------------------------------------------------------------------- workload c

template <int Heads>
struct GcslTransformer {
  static constexpr int d = 128, obs = 4, goal = 4, actions = 9;
  using Stack = nn::GptStack<S, nn::GptConfig<d, Heads, 3>>;
  static constexpr std::size_t arena_size = 2 * nn::Linear<S, obs, d>::arena_size +
                                            ParameterArena<S>::footprint(2 * d) + Stack::arena_size +
                                            nn::Linear<S, d, actions>::arena_size;
  GcslTransformer(ParameterArena<S>& arena_, Rng& rng, bool initialise = true)
      : arena(arena_), embed_state(arena, "embed_state"), embed_goal(arena, "embed_goal"),
        pos(arena.take("pos", {1, 2, d})), stack(arena, "", rng), head(arena, "head") {
    if (!initialise) return;
    embed_state.init_default(rng);
    embed_goal.init_default(rng);
    stack.init_default(rng);
    head.init_default(rng);
  }
  struct Batch {
    Rows<S, obs> states;
    Rows<S, goal> goals;
    std::vector<int> actions;
  };
  static std::array<Batch, 2> split(const Batch& batch) {
    const int half = int(batch.states.rows()) / 2;
    auto part = [&](int p) {
      return Batch{half_rows(batch.states, p, half), half_rows(batch.goals, p, half), half_of(batch.actions, p, half)};
    };
    return {part(0), part(1)};
  }
  // Mean CE times `share`; the gradients accumulate in the arena.
  S step(const Batch& batch, S share = 1) {
    const int b = int(batch.states.rows());
    embed_state.forward(batch.states, state_tokens);
    embed_goal.forward(batch.goals, goal_tokens);
    const Eigen::Map<const RowVec<S, d>> pos0(pos.value), pos1(pos.value + d);
    tokens.resize(2 * b, d);
    for (int r = 0; r < b; ++r) {
      tokens.row(2 * r) = state_tokens.row(r) + pos0;
      tokens.row(2 * r + 1) = goal_tokens.row(r) + pos1;
    }
    const auto& y = stack.forward(tokens, b, ws);
    last.resize(b, d);
    for (int r = 0; r < b; ++r) last.row(r) = y.row(2 * r + 1);
    head.forward(last, logits);
    const S loss = share * nn::softmax_cross_entropy<S, actions>(logits, batch.actions, dlogits);
    dlogits *= share;
    head.backward(last, dlogits, &dlast);
    dy.setZero(2 * b, d);
    for (int r = 0; r < b; ++r) dy.row(2 * r + 1) = dlast.row(r);
    stack.backward(tokens, dy, ws, &dy);
    Eigen::Map<RowVec<S, d>> dpos0(pos.grad), dpos1(pos.grad + d);
    for (int r = 0; r < b; ++r) {
      state_tokens.row(r) = dy.row(2 * r);
      goal_tokens.row(r) = dy.row(2 * r + 1);
      dpos0 += dy.row(2 * r);
      dpos1 += dy.row(2 * r + 1);
    }
    embed_state.backward(batch.states, state_tokens, nullptr);
    embed_goal.backward(batch.goals, goal_tokens, nullptr);
    return loss;
  }
  static double train_flops(double b) {
    return 3 * (2 * b * d * (obs + goal) + block_forward_flops(b, 2, d, 3) + 2 * b * d * actions);
  }

  ParameterArena<S>& arena;
  nn::Linear<S, obs, d> embed_state, embed_goal;
  ParameterArena<S>::Slice pos;
  Stack stack;
  nn::Linear<S, d, actions> head;
  typename Stack::Workspace ws;
  Rows<S, d> state_tokens, goal_tokens, tokens, last, dlast, dy;
  Rows<S, actions> logits, dlogits;
};

template <int Heads>
void c_gcsl_tf_train(benchmark::State& state) {
  using Model = GcslTransformer<Heads>;
  Rng rng(0);
  constexpr int batch = 256;
  std::vector<typename Model::Batch> batches(pool);
  for (auto& b : batches) {
    b.states.resize(batch, Model::obs);
    b.goals.resize(batch, Model::goal);
    fill_normal(b.states, rng);
    fill_normal(b.goals, rng);
    b.actions.resize(batch);
    for (auto& a : b.actions) a = int(rng.below(Model::actions));
  }
  train_loop<Model>(state, rng, batches, Model::train_flops(batch));
}

// ------------------------------------------------------------------------- workload b

template <int Heads>
struct DecisionTransformer {
  static constexpr int d = 128, state_dim = 17, act_dim = 6, context = 20, length = 3 * context;
  using Stack = nn::GptStack<S, nn::GptConfig<d, Heads, 3>>;
  static constexpr std::size_t arena_size =
      nn::Embedding<S, 1000, d>::arena_size + nn::Linear<S, 1, d>::arena_size + nn::Linear<S, state_dim, d>::arena_size +
      nn::Linear<S, act_dim, d>::arena_size + nn::LayerNorm<S, d>::arena_size + Stack::arena_size +
      nn::Linear<S, d, act_dim>::arena_size;
  DecisionTransformer(ParameterArena<S>& arena_, Rng& rng, bool initialise = true)
      : arena(arena_), embed_timestep(arena, "embed_timestep"), embed_return(arena, "embed_return"),
        embed_state(arena, "embed_state"), embed_action(arena, "embed_action"), embed_ln(arena, "embed_ln"),
        stack(arena, "", rng), head(arena, "head.0") {
    if (!initialise) return;
    embed_timestep.init_default(rng);
    embed_return.init_default(rng);
    embed_state.init_default(rng);
    embed_action.init_default(rng);
    embed_ln.init_default();
    stack.init_default(rng);
    head.init_default(rng);
  }
  struct Batch {  // B·K rows each, row b·K + k
    Rows<S, state_dim> states;
    Rows<S, act_dim> actions;
    Rows<S, 1> returns;
    std::vector<int> timesteps;
    Rows<S, act_dim> targets;  // B·3K rows
  };
  static std::array<Batch, 2> split(const Batch& batch) {
    const int half = int(batch.states.rows()) / context / 2;  // sequences
    auto part = [&](int p) {
      return Batch{half_rows(batch.states, p, half, context), half_rows(batch.actions, p, half, context),
                   half_rows(batch.returns, p, half, context), half_of(batch.timesteps, p, half, context),
                   half_rows(batch.targets, p, half, 3 * context)};
    };
    return {part(0), part(1)};
  }
  S step(const Batch& batch, S share = 1) {
    const int steps = int(batch.states.rows()), b = steps / context;
    embed_timestep.forward(batch.timesteps, time);
    embed_return.forward(batch.returns, r_tok);
    embed_state.forward(batch.states, s_tok);
    embed_action.forward(batch.actions, a_tok);
    tokens.resize(3 * steps, d);
    for (int i = 0; i < steps; ++i) {
      tokens.row(3 * i) = r_tok.row(i) + time.row(i);
      tokens.row(3 * i + 1) = s_tok.row(i) + time.row(i);
      tokens.row(3 * i + 2) = a_tok.row(i) + time.row(i);
    }
    embed_ln.forward(tokens, normed, embed_ln_ws);
    const auto& y = stack.forward(normed, b, ws);
    head.forward(y, out);
    nn::Tanh::forward(out, out);
    const S loss = share * nn::mean_squared_error<S, act_dim>(out, batch.targets, dout);
    dout *= share;
    nn::Tanh::backward(out, dout, dout);
    head.backward(y, dout, &dy);
    stack.backward(normed, dy, ws, &dy);
    embed_ln.backward(tokens, dy, embed_ln_ws, &dy);
    for (int i = 0; i < steps; ++i) {
      r_tok.row(i) = dy.row(3 * i);
      s_tok.row(i) = dy.row(3 * i + 1);
      a_tok.row(i) = dy.row(3 * i + 2);
      time.row(i) = r_tok.row(i) + s_tok.row(i) + a_tok.row(i);
    }
    embed_return.backward(batch.returns, r_tok, nullptr);
    embed_state.backward(batch.states, s_tok, nullptr);
    embed_action.backward(batch.actions, a_tok, nullptr);
    embed_timestep.backward(batch.timesteps, time);
    return loss;
  }
  static double train_flops(double b) {
    return 3 * (2 * b * context * d * (1 + state_dim + act_dim) + block_forward_flops(b, length, d, 3) +
                2 * b * length * d * act_dim);
  }

  ParameterArena<S>& arena;
  nn::Embedding<S, 1000, d> embed_timestep;
  nn::Linear<S, 1, d> embed_return;
  nn::Linear<S, state_dim, d> embed_state;
  nn::Linear<S, act_dim, d> embed_action;
  nn::LayerNorm<S, d> embed_ln;
  Stack stack;
  nn::Linear<S, d, act_dim> head;
  typename nn::LayerNorm<S, d>::Workspace embed_ln_ws;
  typename Stack::Workspace ws;
  Rows<S, d> time, r_tok, s_tok, a_tok, tokens, normed, dy;
  Rows<S, act_dim> out, dout;
};

template <int Heads>
void b_dt_train(benchmark::State& state) {
  using Model = DecisionTransformer<Heads>;
  Rng rng(0);
  constexpr int batch = 64, steps = batch * Model::context;
  std::vector<typename Model::Batch> batches(pool);
  for (auto& b : batches) {
    b.states.resize(steps, Model::state_dim);
    b.actions.resize(steps, Model::act_dim);
    b.returns.resize(steps, 1);
    b.targets.resize(3 * steps, Model::act_dim);
    fill_normal(b.states, rng);
    fill_normal(b.actions, rng);
    fill_normal(b.returns, rng);
    for (Eigen::Index i = 0; i < b.targets.size(); ++i) b.targets.data()[i] = S(rng.uniform(-1.0, 1.0));
    b.timesteps.resize(steps);
    for (auto& t : b.timesteps) t = int(rng.below(1000));
  }
  train_loop<Model>(state, rng, batches, Model::train_flops(batch));
}

// ------------------------------------------------------------------------- the report's S size

template <int GroupSize>
void s_gcsl_encdec_train(benchmark::State& state) {
  using Model = bench::GcslEncoderDecoder<S, GroupSize>;
  Rng rng(0);
  constexpr int batch = 256;
  std::vector<typename Model::Batch> batches(pool);
  for (auto& b : batches) {
    b.states.resize(batch * Model::states, Model::obs);
    b.goals.resize(batch, Model::goal);
    fill_normal(b.states, rng);
    fill_normal(b.goals, rng);
    // Hindsight mask: s_0..s_t1 and the goal slot visible, t1 uniform in [0, 49).
    b.padding.assign(std::size_t(batch) * Model::length, 1);
    for (int r = 0; r < batch; ++r) {
      const int t1 = int(rng.below(Model::states - 1));
      for (int t = 0; t <= t1; ++t) b.padding[std::size_t(r * Model::length + t)] = 0;
      b.padding[std::size_t(r * Model::length + Model::states)] = 0;
    }
    b.actions.resize(batch);
    for (auto& a : b.actions) a = int(rng.below(Model::actions));
  }
  train_loop<Model>(state, rng, batches, Model::train_flops(batch));
}

BENCHMARK(b_dt_train<1>)->Name("b_dt_train/d128-L3-H1-T60-B64")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(b_dt_train<4>)->Name("b_dt_train/d128-L3-H4-T60-B64")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(c_gcsl_tf_train<1>)->Name("c_gcsl_tf_train/d128-L3-H1-T2-B256")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(c_gcsl_tf_train<4>)->Name("c_gcsl_tf_train/d128-L3-H4-T2-B256")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(s_gcsl_encdec_train<0>)->Name("s_gcsl_encdec_train/d8-2+2-ff32-H1-T51-B256")->Arg(1)->Arg(2)->UseRealTime();
BENCHMARK(s_gcsl_encdec_train<16>)
    ->Name("s_gcsl_encdec_train_grouped/d8-2+2-ff32-H1-T51-B256")
    ->Arg(1)
    ->Arg(2)
    ->UseRealTime();

}  // namespace
