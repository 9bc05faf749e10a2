// Steady state allocates nothing: a training step of transformer stacks — an encoder and a
// decoder (the report's S-size shape, dropout on, hindsight key padding, one decoder query,
// Linear head, cross-entropy, Adam) and a GPT stack (causal) — after one warm-up. Eigen's own
// allocations are caught by EIGEN_RUNTIME_NO_MALLOC, everything else by counting operator new.
// Part of the test_no_allocation binary (counting_allocator.hpp).
#include <doctest/doctest.h>

#include "counting_allocator.hpp"

#include <atomic>
#include <cstdint>
#include <cstdlib>
#include <new>
#include <vector>

#include "gcrl/nn/adam.hpp"
#include "gcrl/nn/decoder_stack.hpp"
#include "gcrl/nn/encoder_stack.hpp"
#include "gcrl/nn/gpt_stack.hpp"
#include "gcrl/nn/linear.hpp"
#include "gcrl/nn/losses.hpp"


using namespace gcrl;

template <class F>
void check_no_allocation(F&& iteration) {
  iteration();  // warm-up: workspaces are sized here
  const long before = allocations.load();
  Eigen::internal::set_is_malloc_allowed(false);
  for (int i = 0; i < 3; ++i) iteration();
  Eigen::internal::set_is_malloc_allowed(true);
  CHECK(allocations.load() - before == 0);
}

template <int Threads>
void check_encoder_decoder() {
  nn::set_num_threads(Threads);
  using Config = nn::TransformerConfig<8, 1, 32, nn::ReLU, 2, 0.1>;
  using Encoder = nn::TransformerEncoder<float, Config>;
  using Decoder = nn::TransformerDecoder<float, Config>;
  using Head = nn::Linear<float, 8, 4>;
  const int batch = 16, length = 51;
  ParameterArena<float> arena(Encoder::arena_size + Decoder::arena_size + Head::arena_size);
  Rng rng(1);
  Encoder encoder(arena, "encoder", rng);
  Decoder decoder(arena, "decoder", rng);
  Head head(arena, "head");
  encoder.init_default(rng);
  decoder.init_default(rng);
  head.init_default(rng);
  nn::Adam<float> adam(arena, {1e-3, 0.9, 0.999, 1e-8, 0.0});
  Rows<float, 8> tokens(batch * length, 8), query(batch, 8);
  for (Eigen::Index i = 0; i < tokens.size(); ++i) tokens.data()[i] = float(rng.normal());
  for (Eigen::Index i = 0; i < query.size(); ++i) query.data()[i] = float(rng.normal());
  std::vector<std::uint8_t> padding(std::size_t(batch) * length, 0);
  for (int b = 0; b < batch; ++b)
    for (int t = 5 + b; t < length - 1; ++t) padding[std::size_t(b * length + t)] = 1;
  std::vector<int> targets(batch);
  for (auto& target : targets) target = int(rng.below(4));
  const nn::AttentionMask mask{.key_padding = padding};
  Encoder::Workspace encoder_ws;
  Decoder::Workspace decoder_ws;
  Rows<float, 4> logits, dlogits;
  Rows<float, 8> dquery, dmemory, dtokens;
  check_no_allocation([&] {
    arena.zero_grad();
    const auto& memory = encoder.forward(tokens, batch, mask, encoder_ws);
    const auto& decoded = decoder.forward(query, memory, batch, {}, mask, decoder_ws);
    head.forward(decoded, logits);
    nn::softmax_cross_entropy<float, 4>(logits, targets, dlogits);
    head.backward(decoded, dlogits, &dquery);
    decoder.backward(query, memory, dquery, decoder_ws, &dquery, &dmemory);
    encoder.backward(tokens, dmemory, encoder_ws, &dtokens);
    adam.step(arena);
  });
  nn::set_num_threads(1);
}

template <int Threads>
void check_gpt() {
  nn::set_num_threads(Threads);
  using Stack = nn::GptStack<float, nn::GptConfig<32, 4, 2, 0.1>>;
  const int batch = 4, length = 60;
  ParameterArena<float> arena(Stack::arena_size);
  Rng rng(2);
  Stack stack(arena, "", rng);
  stack.init_default(rng);
  nn::Adam<float> adam(arena, {1e-3, 0.9, 0.999, 1e-8, 0.0});
  Rows<float, 32> x(batch * length, 32), dy(batch * length, 32), dx;
  for (Eigen::Index i = 0; i < x.size(); ++i) x.data()[i] = float(rng.normal());
  for (Eigen::Index i = 0; i < dy.size(); ++i) dy.data()[i] = float(rng.normal());
  Stack::Workspace ws;
  check_no_allocation([&] {
    arena.zero_grad();
    stack.forward(x, batch, ws);
    stack.backward(x, dy, ws, &dx);
    adam.step(arena);
  });
  nn::set_num_threads(1);
}

TEST_CASE("no allocation: encoder + decoder stacks training step, one thread") { check_encoder_decoder<1>(); }
TEST_CASE("no allocation: encoder + decoder stacks training step, two threads") { check_encoder_decoder<2>(); }
TEST_CASE("no allocation: GPT stack training step, one and two threads") {
  check_gpt<1>();
  check_gpt<2>();
}
