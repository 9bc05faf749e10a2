// Transformer blocks and stacks: finite-difference gradient checks in double for the pre-LN
// encoder, decoder and GPT blocks and their stacks (each with the mask kind it is used with,
// and once through a replayed dropout mask), the tanh GELU, and golden values against
// PyTorch's TransformerEncoderLayer / TransformerDecoderLayer / TransformerEncoder /
// TransformerDecoder (norm_first=True, batch_first=True) and torch_bench.py's GPT Block
// (fixtures from scripts/make_block_fixtures).
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "../golden_check.hpp"
#include "../gradient_check.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/batch_halves.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/decoder_stack.hpp"
#include "gcrl/nn/encoder_stack.hpp"
#include "gcrl/nn/gpt_stack.hpp"

using namespace gcrl;
using namespace gcrl::nn;

namespace {

constexpr double step = 1e-5;       // central differences: truncation ~1e-10, rounding ~1e-10
constexpr std::size_t checks = 40;  // entries checked per tensor

template <int D>
Rows<double, D> random_rows(int rows, Rng& rng) {
  Rows<double, D> x(rows, D);
  for (int i = 0; i < x.size(); ++i) x.data()[i] = rng.normal();
  return x;
}

// Every parameter random (biases and norm affine parameters too), so every gradient is exercised.
void randomize(ParameterArena<double>& arena, Rng& rng) {
  for (const auto& tensor : arena.tensors()) {
    const bool norm_weight = tensor.shape.size() == 1 && tensor.name.ends_with("weight");
    for (auto& v : arena.value_of(tensor)) v = norm_weight ? 1.0 + 0.3 * rng.normal() : 0.4 * rng.normal();
  }
}

template <int D>
double project(const Rows<double, D>& y, const Rows<double, D>& r) {
  return (y.array() * r.array()).sum();
}

// Central differences with relative errors floored at `floor` (a gradient below it is judged
// by its absolute error: the loss's rounding, ~1e-15 over a 2e-5 step, is ~5e-11).
double gradient_error(std::span<double> values, std::span<const double> analytic, const std::function<double()>& loss,
                      std::size_t stride, double floor = 1e-7) {
  double worst = 0.0;
  for (std::size_t i = 0; i < values.size(); i += stride) {
    const double original = values[i];
    values[i] = original + step;
    const double plus = loss();
    values[i] = original - step;
    const double minus = loss();
    values[i] = original;
    worst = std::max(worst, testing::relative_error(analytic[i], (plus - minus) / (2 * step), floor));
  }
  return worst;
}

// Every tensor of the arena. The key bias b_k (the middle third of an attention's in-projection
// bias) has a gradient of exactly zero — q·b_k shifts every score of a row alike, and softmax
// ignores that — so there the test asks for zero.
void check_parameters(ParameterArena<double>& arena, const std::function<double()>& loss) {
  for (const auto& tensor : arena.tensors()) {
    auto values = arena.value_of(tensor);
    auto grads = arena.grad_of(tensor);
    const std::size_t stride = std::max<std::size_t>(1, tensor.size / checks);
    INFO("tensor ", tensor.name);
    if (tensor.name.ends_with("in_proj_bias") || tensor.name.ends_with("qkv.bias")) {
      const std::size_t d = tensor.size / 3;
      CHECK(gradient_error(values.first(d), grads.first(d), loss, 1) < 1e-6);
      CHECK(gradient_error(values.last(d), grads.last(d), loss, 1) < 1e-6);
      for (double g : grads.subspan(d, d)) CHECK(std::abs(g) < 1e-12);
    } else {
      CHECK(gradient_error(values, grads, loss, stride) < 1e-6);
    }
  }
}

template <int D>
void check_input(Rows<double, D>& x, const Rows<double, D>& dx, const std::function<double()>& loss,
                 const char* what, double floor = 1e-7) {
  REQUIRE(dx.rows() == x.rows());
  const double error =
      gradient_error({x.data(), std::size_t(x.size())}, {dx.data(), std::size_t(dx.size())}, loss, 1, floor);
  INFO(what, ": ", error);
  CHECK(error < 1e-6);
}

// Key padding for `batch` sequences of `length`, shaped like the hindsight mask: sequence b
// hides the b + 1 keys before its last one.
std::vector<std::uint8_t> padding(int batch, int length) {
  std::vector<std::uint8_t> hidden(std::size_t(batch * length), 0);
  for (int b = 0; b < batch; ++b)
    for (int t = length - 2 - b; t < length - 1; ++t) hidden[std::size_t(b * length + t)] = 1;
  return hidden;
}

using Small = TransformerConfig<8, 2, 16, ReLU, 2>;
using SmallGelu = TransformerConfig<8, 2, 16, GELU, 2>;

}  // namespace

TEST_CASE("GELU (tanh): GPT-2's formula, and backward matches finite differences") {
  Rng rng(1);
  Rows<double, 7> x = random_rows<7>(5, rng) * 2.5;
  const auto r = random_rows<7>(5, rng);
  Rows<double, 7> y, dx;
  GELUTanh::forward(x, y);
  for (int i = 0; i < x.size(); ++i) {
    const double v = x.data()[i];
    const double expected = 0.5 * v * (1 + std::tanh(std::sqrt(2 / M_PI) * (v + 0.044715 * v * v * v)));
    CHECK(y.data()[i] == doctest::Approx(expected).epsilon(1e-14));
  }
  GELUTanh::backward(x, r, dx);
  auto loss = [&] {
    Rows<double, 7> out;
    GELUTanh::forward(x, out);
    return project(out, r);
  };
  check_input(x, dx, loss, "dx", 1e-4);  // GELU′ crosses zero near x = −0.75
}

TEST_CASE("encoder block: torch's names, gradients with key padding and through a replayed dropout mask") {
  Rng rng(2);
  using Block = TransformerEncoderBlock<double, SmallGelu>;
  ParameterArena<double> arena(Block::arena_size);
  Block block(arena, "layer", rng);
  const std::vector<std::string> names{"layer.self_attn.in_proj_weight", "layer.self_attn.in_proj_bias",
                                       "layer.self_attn.out_proj.weight", "layer.self_attn.out_proj.bias",
                                       "layer.linear1.weight", "layer.linear1.bias", "layer.linear2.weight",
                                       "layer.linear2.bias", "layer.norm1.weight", "layer.norm1.bias",
                                       "layer.norm2.weight", "layer.norm2.bias"};
  REQUIRE(arena.tensors().size() == names.size());
  for (std::size_t i = 0; i < names.size(); ++i) CHECK(arena.tensors()[i].name == names[i]);
  randomize(arena, rng);
  const int batch = 3, length = 5;
  auto x = random_rows<8>(batch * length, rng);
  const auto r = random_rows<8>(batch * length, rng);
  const auto pad = padding(batch, length);
  const AttentionMask mask{.key_padding = pad};
  Block::Workspace ws;
  block.forward(x, batch, mask, ws);
  arena.zero_grad();
  Rows<double, 8> dx = r;
  block.backward(x, dx, ws, &dx);  // dx aliasing dy
  auto loss = [&] {
    Block::Workspace scratch;
    return project(block.forward(x, batch, mask, scratch), r);
  };
  check_parameters(arena, loss);
  check_input(x, dx, loss, "dx");
}

TEST_CASE("encoder block with dropout: seeded in training, identity in evaluation, exact gradient of a mask") {
  using Config = TransformerConfig<8, 2, 16, ReLU, 1, 0.3>;
  using Block = TransformerEncoderBlock<double, Config>;
  Rng rng(33);
  ParameterArena<double> arena(Block::arena_size);
  Block block(arena, "", rng);
  CHECK(arena.tensors().front().name == "self_attn.in_proj_weight");
  randomize(arena, rng);
  const int batch = 2, length = 4;
  auto x = random_rows<8>(batch * length, rng);
  const auto r = random_rows<8>(batch * length, rng);
  Block::Workspace ws, other;
  // Evaluation: deterministic, and the same as a dropout-free block.
  block.set_training(false);
  const Rows<double, 8> eval = block.forward(x, batch, {}, ws);
  CHECK(block.forward(x, batch, {}, other) == eval);
  // Training: masks differ from call to call.
  block.set_training(true);
  const Rows<double, 8> first = block.forward(x, batch, {}, other);
  CHECK(first != eval);
  CHECK(block.forward(x, batch, {}, other) != first);
  // Gradient through one set of masks: replay the streams before every forward.
  std::vector<Rng> saved;
  block.for_each_rng([&](Rng& stream) { saved.push_back(stream); });
  auto replay = [&] {
    std::size_t i = 0;
    block.for_each_rng([&](Rng& stream) { stream = saved[i++]; });
  };
  block.forward(x, batch, {}, ws);
  arena.zero_grad();
  Rows<double, 8> dx;
  block.backward(x, r, ws, &dx);
  auto loss = [&] {
    replay();
    Block::Workspace scratch;
    return project(block.forward(x, batch, {}, scratch), r);
  };
  check_parameters(arena, loss);
  check_input(x, dx, loss, "dx");
}

TEST_CASE("decoder block: causal self-attention, cross-attention to a padded memory, memory gradient") {
  Rng rng(4);
  using Block = TransformerDecoderBlock<double, Small>;
  ParameterArena<double> arena(Block::arena_size);
  Block block(arena, "layer", rng);
  CHECK(arena.find("layer.multihead_attn.in_proj_weight") != nullptr);
  CHECK(arena.find("layer.norm3.bias") != nullptr);
  randomize(arena, rng);
  const int batch = 2, tq = 3, tk = 6;
  auto x = random_rows<8>(batch * tq, rng);
  auto memory = random_rows<8>(batch * tk, rng);
  const auto r = random_rows<8>(batch * tq, rng);
  const auto pad = padding(batch, tk);
  const AttentionMask causal{.causal = true}, memory_mask{.key_padding = pad};
  Block::Workspace ws;
  block.forward(x, memory, batch, causal, memory_mask, ws);
  arena.zero_grad();
  Rows<double, 8> dx, dmemory = Rows<double, 8>::Zero(batch * tk, 8);
  block.backward(x, memory, r, ws, &dx, &dmemory);
  auto loss = [&] {
    Block::Workspace scratch;
    return project(block.forward(x, memory, batch, causal, memory_mask, scratch), r);
  };
  check_parameters(arena, loss);
  check_input(x, dx, loss, "dx");
  check_input(memory, dmemory, loss, "dmemory");
  for (std::size_t row = 0; row < pad.size(); ++row)
    if (pad[row]) CHECK(dmemory.row(Eigen::Index(row)).isZero());  // hidden keys: no gradient
}

TEST_CASE("GPT block: torch_bench's names, causal gradients") {
  Rng rng(5);
  using Config = GptConfig<8, 2>;
  using Block = GptBlock<double, Config>;
  static_assert(Config::feed_forward == 32 && std::is_same_v<Config::FeedForwardActivation, GELUTanh>);
  ParameterArena<double> arena(Block::arena_size);
  Block block(arena, "blocks.0", rng);
  for (const char* name : {"attn.qkv.weight", "attn.qkv.bias", "attn.proj.weight", "attn.proj.bias", "mlp.0.weight",
                           "mlp.0.bias", "mlp.2.weight", "mlp.2.bias", "ln1.weight", "ln1.bias", "ln2.weight",
                           "ln2.bias"})
    CHECK(arena.find(std::string("blocks.0.") + name) != nullptr);
  CHECK(arena.tensors().size() == 12);
  randomize(arena, rng);
  const int batch = 2, length = 5;
  auto x = random_rows<8>(batch * length, rng);
  const auto r = random_rows<8>(batch * length, rng);
  const AttentionMask causal{.causal = true};
  Block::Workspace ws;
  block.forward(x, batch, causal, ws);
  arena.zero_grad();
  Rows<double, 8> dx;
  block.backward(x, r, ws, &dx);
  auto loss = [&] {
    Block::Workspace scratch;
    return project(block.forward(x, batch, causal, scratch), r);
  };
  check_parameters(arena, loss);
  check_input(x, dx, loss, "dx");
}

TEST_CASE("encoder stack: layers.{i} and norm, gradients with key padding") {
  Rng rng(6);
  using Stack = TransformerEncoder<double, Small>;
  ParameterArena<double> arena(Stack::arena_size);
  Stack stack(arena, "encoder", rng);
  CHECK(arena.find("encoder.layers.1.linear2.bias") != nullptr);
  CHECK(arena.tensors().back().name == "encoder.norm.bias");
  CHECK(arena.tensors().size() == 2 * 12 + 2);
  randomize(arena, rng);
  const int batch = 3, length = 4;
  auto x = random_rows<8>(batch * length, rng);
  const auto r = random_rows<8>(batch * length, rng);
  const auto pad = padding(batch, length);
  const AttentionMask mask{.key_padding = pad};
  Stack::Workspace ws;
  stack.forward(x, batch, mask, ws);
  arena.zero_grad();
  Rows<double, 8> dx;
  stack.backward(x, r, ws, &dx);
  auto loss = [&] {
    Stack::Workspace scratch;
    return project(stack.forward(x, batch, mask, scratch), r);
  };
  check_parameters(arena, loss);
  check_input(x, dx, loss, "dx");
  // A second step accumulates: the gradients double.
  const std::vector<double> once(arena.grads().begin(), arena.grads().end());
  stack.forward(x, batch, mask, ws);
  stack.backward(x, r, ws, nullptr);
  for (std::size_t i = 0; i < once.size(); i += 97) CHECK(arena.grads()[i] == doctest::Approx(2 * once[i]));
}

TEST_CASE("decoder stack: gradients of target and memory, causal target mask, padded memory") {
  Rng rng(7);
  using Stack = TransformerDecoder<double, SmallGelu>;
  ParameterArena<double> arena(Stack::arena_size);
  Stack stack(arena, "decoder", rng);
  CHECK(arena.tensors().size() == 2 * 18 + 2);
  randomize(arena, rng);
  const int batch = 2, tq = 3, tk = 5;
  auto tgt = random_rows<8>(batch * tq, rng);
  auto memory = random_rows<8>(batch * tk, rng);
  const auto r = random_rows<8>(batch * tq, rng);
  const auto pad = padding(batch, tk);
  const AttentionMask causal{.causal = true}, memory_mask{.key_padding = pad};
  Stack::Workspace ws;
  stack.forward(tgt, memory, batch, causal, memory_mask, ws);
  arena.zero_grad();
  Rows<double, 8> dtgt, dmemory;
  stack.backward(tgt, memory, r, ws, &dtgt, &dmemory);
  auto loss = [&] {
    Stack::Workspace scratch;
    return project(stack.forward(tgt, memory, batch, causal, memory_mask, scratch), r);
  };
  check_parameters(arena, loss);
  check_input(tgt, dtgt, loss, "dtgt");
  check_input(memory, dmemory, loss, "dmemory");
}

TEST_CASE("BatchHalves: a GPT stack trained by halves of the batch on two threads gets the whole batch's gradients") {
  Rng rng(9);
  using Stack = GptStack<double, GptConfig<8, 2, 2>>;
  ParameterArena<double> arena(Stack::arena_size);
  Stack stack(arena, "", rng);
  randomize(arena, rng);
  BatchHalves<double, Stack> halves(arena, "", rng);
  const int batch = 6, length = 5;
  const auto x = random_rows<8>(batch * length, rng);
  const auto dy = random_rows<8>(batch * length, rng);
  Stack::Workspace ws;
  stack.forward(x, batch, ws);
  arena.zero_grad();
  stack.backward(x, dy, ws, nullptr);
  const std::vector<double> whole(arena.grads().begin(), arena.grads().end());
  for (const int threads : {2, 1}) {  // on one thread the two halves run one after the other
    set_num_threads(threads);
    arena.zero_grad();
    Stack::Workspace part_ws[2];
    halves.run(arena, stack, [&](int part, Stack& model) noexcept {
      const int first = decltype(halves)::first_row(part, batch), rows = decltype(halves)::row_count(part, batch);
      const Rows<double, 8> xs = x.middleRows(first * length, rows * length);
      const Rows<double, 8> dys = dy.middleRows(first * length, rows * length);
      model.forward(xs, rows, part_ws[part]);
      model.backward(xs, dys, part_ws[part], nullptr);
    });
    set_num_threads(1);
    CAPTURE(threads);
    double worst = 0, scale = 0;
    for (std::size_t i = 0; i < whole.size(); ++i) {
      worst = std::max(worst, std::abs(whole[i] - arena.grads()[i]));
      scale = std::max(scale, std::abs(whole[i]));
    }
    CHECK(scale > 0);
    CHECK(worst < 1e-12 * scale);
  }
  CHECK(halves.replica_parameters().values().data() == arena.values().data());  // one set of weights
}

TEST_CASE("GPT stack: blocks.{i} and ln_f, causal gradients") {
  Rng rng(8);
  using Stack = GptStack<double, GptConfig<8, 2, 2>>;
  ParameterArena<double> arena(Stack::arena_size);
  Stack stack(arena, "", rng);
  CHECK(arena.find("blocks.1.attn.qkv.weight") != nullptr);
  CHECK(arena.tensors().back().name == "ln_f.bias");
  randomize(arena, rng);
  const int batch = 2, length = 4;
  auto x = random_rows<8>(batch * length, rng);
  const auto r = random_rows<8>(batch * length, rng);
  Stack::Workspace ws;
  stack.forward(x, batch, ws);
  arena.zero_grad();
  Rows<double, 8> dx;
  stack.backward(x, r, ws, &dx);
  auto loss = [&] {
    Stack::Workspace scratch;
    return project(stack.forward(x, batch, scratch), r);
  };
  check_parameters(arena, loss);
  check_input(x, dx, loss, "dx");
  // Causal: the last token's input does not change earlier outputs.
  Stack::Workspace scratch;
  const Rows<double, 8> before = stack.forward(x, batch, scratch);
  x(length - 1, 0) += 1.0;
  const Rows<double, 8> after = stack.forward(x, batch, scratch);
  CHECK((after.topRows(length - 1) - before.topRows(length - 1)).cwiseAbs().maxCoeff() < 1e-15);
}

// ---------------------------------------------------------------------------- golden PyTorch

namespace {

constexpr int gd = 4;  // the fixtures' d_model (2 heads, feed-forward 8)
using GoldenRelu = TransformerConfig<gd, 2, 8, ReLU, 2>;
using GoldenGelu = TransformerConfig<gd, 2, 8, GELU, 2>;

// The fixture's weights, inputs and masks; after the model ran, its output and gradients.
struct Golden {
  explicit Golden(const std::string& name) : file(SafetensorsFile::load(std::string(GCRL_FIXTURE_DIR) + "/" + name)) {
    x = testing::read_rows<float, gd>(file, "input.x");
    upstream = testing::read_rows<float, gd>(file, "upstream");
    if (file.contains("input.memory")) memory = testing::read_rows<float, gd>(file, "input.memory");
    if (file.contains("mask.key_padding")) key_padding = file.read_vector<std::uint8_t>("mask.key_padding");
    if (file.contains("mask.memory_key_padding"))
      memory_padding = file.read_vector<std::uint8_t>("mask.memory_key_padding");
    causal = file.contains("mask.causal") && file.read_vector<std::uint8_t>("mask.causal")[0] == 1;
    batch = std::stoi(file.metadata("batch"));
  }
  void load(ParameterArena<float>& arena) {
    commit_parameters(arena, stage_parameters(file, arena));
    arena.zero_grad();
  }
  AttentionMask mask() const { return {.causal = causal, .key_padding = key_padding}; }
  AttentionMask memory_mask() const { return {.key_padding = memory_padding}; }
  void compare(const Rows<float, gd>& y, const Rows<float, gd>& dx, const Rows<float, gd>* dmemory,
               const ParameterArena<float>& arena) {
    testing::check_close(y, file.read_vector<float>("output"), "output");
    testing::check_close(dx, file.read_vector<float>("grad.x"), "grad.x");
    if (dmemory) testing::check_close(*dmemory, file.read_vector<float>("grad.memory"), "grad.memory");
    for (const auto& tensor : arena.tensors())
      testing::check_close(arena.grad_of(tensor), file.read_vector<float>("grad." + tensor.name),
                           "gradient of " + tensor.name);
    file.require_all_consumed();
  }

  SafetensorsFile file;
  Rows<float, gd> x, memory, upstream;
  std::vector<std::uint8_t> key_padding, memory_padding;
  bool causal = false;
  int batch = 0;
};

template <class Model>
void golden_self_attention(const std::string& fixture, const std::string& name) {
  Golden golden(fixture);
  ParameterArena<float> arena(Model::arena_size);
  Rng rng(0);
  Model model(arena, name, rng);
  golden.load(arena);
  typename Model::Workspace ws;
  const Rows<float, gd> y = model.forward(golden.x, golden.batch, golden.mask(), ws);
  Rows<float, gd> dx;
  model.backward(golden.x, golden.upstream, ws, &dx);
  golden.compare(y, dx, nullptr, arena);
}

template <class Model>
void golden_decoder(const std::string& fixture, const std::string& name) {
  Golden golden(fixture);
  ParameterArena<float> arena(Model::arena_size);
  Rng rng(0);
  Model model(arena, name, rng);
  golden.load(arena);
  typename Model::Workspace ws;
  const AttentionMask tgt_mask{.causal = golden.causal};
  const Rows<float, gd> y = model.forward(golden.x, golden.memory, golden.batch, tgt_mask, golden.memory_mask(), ws);
  Rows<float, gd> dx, dmemory = Rows<float, gd>::Zero(golden.memory.rows(), gd);
  model.backward(golden.x, golden.memory, golden.upstream, ws, &dx, &dmemory);
  golden.compare(y, dx, &dmemory, arena);
}

}  // namespace

TEST_CASE("golden PyTorch: TransformerEncoderLayer(norm_first=True), ReLU with key padding, GELU causal") {
  golden_self_attention<TransformerEncoderBlock<float, GoldenRelu>>("encoder_layer_relu.safetensors", "layer");
  golden_self_attention<TransformerEncoderBlock<float, GoldenGelu>>("encoder_layer_gelu.safetensors", "layer");
}

TEST_CASE("golden PyTorch: TransformerDecoderLayer(norm_first=True), memory gradient") {
  golden_decoder<TransformerDecoderBlock<float, GoldenRelu>>("decoder_layer_relu.safetensors", "layer");
  golden_decoder<TransformerDecoderBlock<float, GoldenGelu>>("decoder_layer_gelu.safetensors", "layer");
}

TEST_CASE("golden PyTorch: 2-layer TransformerEncoder / TransformerDecoder with final norm, GPT stack") {
  golden_self_attention<TransformerEncoder<float, GoldenRelu>>("encoder_stack.safetensors", "encoder");
  golden_decoder<TransformerDecoder<float, GoldenGelu>>("decoder_stack.safetensors", "decoder");
  golden_self_attention<GptStack<float, GptConfig<gd, 2, 2>>>("gpt_stack.safetensors", "");
}
