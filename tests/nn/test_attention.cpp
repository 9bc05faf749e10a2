// Multi-head attention: the kernels against a naive reference (every mask kind, both
// algorithms, many flash tiles), finite-difference gradients in double for self- and
// cross-attention under each mask and algorithm, mask semantics (a hidden key changes
// nothing, causal never looks ahead), fully hidden rows, attention dropout, the flash path's
// linear memory, and golden values from torch.nn.MultiheadAttention
// (scripts/make_transformer_fixtures).
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "../gradient_check.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/nn/attention.hpp"
#include "gcrl/nn/checkpoint.hpp"

using namespace gcrl;
using namespace gcrl::nn;

namespace {

template <class S, int D>
Rows<S, D> random_rows(int rows, Rng& rng) {
  Rows<S, D> x(rows, D);
  for (int i = 0; i < x.size(); ++i) x.data()[i] = S(rng.normal());
  return x;
}

template <int D>
double project(const Rows<double, D>& y, const Rows<double, D>& r) {
  return (y.array() * r.array()).sum();
}

template <int D>
std::span<double> span_of(Rows<double, D>& x) {
  return {x.data(), std::size_t(x.size())};
}
template <int D>
std::span<const double> cspan_of(const Rows<double, D>& x) {
  return {x.data(), std::size_t(x.size())};
}

// Owns the arrays a mask views.
struct MaskCase {
  explicit MaskCase(std::string name_, bool causal_ = false, std::vector<std::uint8_t> key_padding_ = {},
                    std::vector<int> key_lengths_ = {}, std::vector<std::uint8_t> boolean_ = {})
      : name(std::move(name_)), causal(causal_), key_padding(std::move(key_padding_)),
        key_lengths(std::move(key_lengths_)), boolean(std::move(boolean_)) {}
  std::string name;
  bool causal = false;
  std::vector<std::uint8_t> key_padding;
  std::vector<int> key_lengths;
  std::vector<std::uint8_t> boolean;
  AttentionMask mask() const {
    return AttentionMask{.causal = causal, .key_padding = key_padding, .key_lengths = key_lengths, .boolean = boolean};
  }
};

// Every kind on its own and two combinations, for `batch` sequences of tq queries, tk keys.
// No row is fully hidden (that case has its own test).
std::vector<MaskCase> mask_cases(int batch, int tq, int tk, Rng& rng) {
  std::vector<MaskCase> cases;
  cases.push_back(MaskCase("none"));
  cases.push_back(MaskCase("causal", true));
  MaskCase padding("key padding");
  padding.key_padding.assign(std::size_t(batch) * tk, 0);
  for (int b = 0; b < batch; ++b)
    for (int j = 1; j < tk; ++j) padding.key_padding[std::size_t(b * tk + j)] = rng.uniform() < 0.4;
  cases.push_back(padding);
  MaskCase lengths("key lengths");
  for (int b = 0; b < batch; ++b) lengths.key_lengths.push_back(1 + int(rng.below(std::uint64_t(tk))));
  cases.push_back(lengths);
  MaskCase boolean("boolean");
  boolean.boolean.assign(std::size_t(tq) * tk, 0);
  for (int i = 0; i < tq; ++i) {
    const int visible = int(rng.below(std::uint64_t(tk)));
    for (int j = 0; j < tk; ++j) boolean.boolean[std::size_t(i * tk + j)] = j != visible && rng.uniform() < 0.5;
  }
  cases.push_back(boolean);
  MaskCase causal_padding = padding;
  causal_padding.name = "causal + key padding";
  causal_padding.causal = true;
  cases.push_back(causal_padding);
  MaskCase lengths_boolean = boolean;
  lengths_boolean.name = "key lengths + boolean";
  lengths_boolean.key_lengths = lengths.key_lengths;
  for (int i = 0; i < tq; ++i) lengths_boolean.boolean[std::size_t(i * tk)] = 0;  // key 0 stays visible
  cases.push_back(lengths_boolean);
  return cases;
}

// softmax(scale·QKᵀ with hidden keys at −∞)V for one (b, h), straight from the definition;
// a fully hidden row gives zero.
template <class S>
void reference_attention(const attention::Problem<S>& p, S* o, int ldo) {
  for (int b = 0; b < p.batch; ++b) {
    for (int h = 0; h < p.heads; ++h) {
      const S* q = p.at(p.q, p.ldq, p.tq, b, h);
      const S* k = p.at(p.k, p.ldk, p.tk, b, h);
      const S* v = p.at(p.v, p.ldv, p.tk, b, h);
      S* out = p.at(o, ldo, p.tq, b, h);
      for (int i = 0; i < p.tq; ++i) {
        std::vector<double> w(std::size_t(p.tk), 0.0);
        double max = -std::numeric_limits<double>::infinity();
        for (int j = 0; j < p.tk; ++j) {
          if (p.mask.hidden(b, i, j, p.tk)) continue;
          double s = 0;
          for (int c = 0; c < p.head_dim; ++c) s += double(q[i * p.ldq + c]) * double(k[j * p.ldk + c]);
          w[std::size_t(j)] = s * double(p.scale());
          max = std::max(max, w[std::size_t(j)]);
        }
        double sum = 0;
        for (int j = 0; j < p.tk; ++j) {
          w[std::size_t(j)] = p.mask.hidden(b, i, j, p.tk) ? 0.0 : std::exp(w[std::size_t(j)] - max);
          sum += w[std::size_t(j)];
        }
        for (int c = 0; c < p.head_dim; ++c) {
          double acc = 0;
          for (int j = 0; j < p.tk; ++j) acc += w[std::size_t(j)] * double(v[j * p.ldv + c]);
          out[i * ldo + c] = sum > 0 ? S(acc / sum) : S(0);
        }
      }
    }
  }
}

// Runs the kernels on `problem` with `algorithm`, returning O.
template <class S>
std::vector<S> run_forward(const attention::Problem<S>& problem, AttentionAlgorithm algorithm, int ldo) {
  std::vector<S> out(std::size_t(problem.batch) * problem.tq * ldo, S(0));
  std::vector<S> saved(attention::saved_size(problem, algorithm));
  std::vector<S> scratch(std::size_t(attention::parts_for(problem.items())) * attention::forward_scratch(problem, algorithm));
  attention::forward(problem, algorithm, out.data(), ldo, saved.data(), scratch.data());
  return out;
}

template <class S>
double max_difference(const std::vector<S>& a, const std::vector<S>& b) {
  double worst = 0;
  for (std::size_t i = 0; i < a.size(); ++i) worst = std::max(worst, std::abs(double(a[i]) - double(b[i])));
  return worst;
}

// testing::max_gradient_error with a central step of 1e-5 instead of 1e-6: the loss sums
// ~100 products, and its rounding noise (~1e-14) over a step of 1e-6 swamps small entries.
inline double gradient_error(std::span<double> values, std::span<const double> analytic,
                             const std::function<double()>& loss, std::size_t stride = 1) {
  return testing::max_gradient_error(values, analytic, loss, stride, 1e-5);
}

// Every tensor of the arena, except that the key bias b_k (in_proj_bias[D, 2D)) has a
// gradient of exactly zero — q·(k_j + b_k) shifts every score of a row alike, and softmax
// ignores that — so there the test asks for zero instead.
template <int D>
void check_attention_gradients(ParameterArena<double>& arena, const std::function<double()>& loss) {
  for (const auto& tensor : arena.tensors()) {
    auto values = arena.value_of(tensor);
    auto grads = arena.grad_of(tensor);
    INFO("tensor ", tensor.name);
    if (tensor.name.ends_with("in_proj_bias")) {
      CHECK(gradient_error(values.first(D), grads.first(D), loss) < 1e-6);
      CHECK(gradient_error(values.last(D), grads.last(D), loss) < 1e-6);
      for (double g : grads.subspan(D, D)) CHECK(std::abs(g) < 1e-12);
    } else {
      CHECK(gradient_error(values, grads, loss, std::max<std::size_t>(1, tensor.size / 200)) < 1e-6);
    }
  }
}

// Gradient check of a self-attention layer (parameters and input) under one mask.
template <int D, int H>
void check_self_attention(const MaskCase& mask_case, AttentionAlgorithm algorithm, int batch, int length, Rng& rng,
                          double dropout = 0.0) {
  using Attention = MultiHeadAttention<double, D, H>;
  ParameterArena<double> arena(Attention::arena_size);
  Attention attn(arena, "attn", dropout, Rng(99));
  attn.init_default(rng);
  for (int i = 0; i < attn.in_proj_bias.size(); ++i) attn.in_proj_bias[i] = 0.1 * rng.normal();
  attn.set_algorithm(algorithm);
  attn.set_flash_tiles(3, 4);  // many tiles, ragged edges
  const AttentionMask mask = mask_case.mask();
  auto x = random_rows<double, D>(batch * length, rng);
  auto r = random_rows<double, D>(batch * length, rng);
  const auto rng_state = attn.rng().state();  // the same dropout mask in every forward
  typename Attention::Workspace ws;
  attn.forward(x, batch, mask, ws);
  arena.zero_grad();
  Rows<double, D> dx;
  attn.backward(x, r, ws, &dx);
  auto loss = [&] {
    attn.rng().set_state(rng_state);
    typename Attention::Workspace scratch;
    return project(attn.forward(x, batch, mask, scratch), r);
  };
  INFO("self-attention, mask ", mask_case.name, ", algorithm ", int(algorithm), ", heads ", H);
  check_attention_gradients<D>(arena, loss);
  CHECK(gradient_error(span_of(x), cspan_of(dx), loss) < 1e-6);
}

template <int D, int H>
void check_cross_attention(const MaskCase& mask_case, AttentionAlgorithm algorithm, int batch, int tq, int tk,
                           Rng& rng, double dropout = 0.0) {
  using Attention = MultiHeadAttention<double, D, H>;
  ParameterArena<double> arena(Attention::arena_size);
  Attention attn(arena, "attn", dropout, Rng(98));
  attn.init_default(rng);
  for (int i = 0; i < attn.in_proj_bias.size(); ++i) attn.in_proj_bias[i] = 0.1 * rng.normal();
  attn.set_algorithm(algorithm);
  attn.set_flash_tiles(2, 3);
  const AttentionMask mask = mask_case.mask();
  auto query = random_rows<double, D>(batch * tq, rng);
  auto memory = random_rows<double, D>(batch * tk, rng);
  auto r = random_rows<double, D>(batch * tq, rng);
  const auto rng_state = attn.rng().state();
  typename Attention::Workspace ws;
  attn.forward(query, memory, batch, mask, ws);
  arena.zero_grad();
  Rows<double, D> dquery, dmemory;
  attn.backward(query, memory, r, ws, &dquery, &dmemory);
  auto loss = [&] {
    attn.rng().set_state(rng_state);
    typename Attention::Workspace scratch;
    return project(attn.forward(query, memory, batch, mask, scratch), r);
  };
  INFO("cross-attention, mask ", mask_case.name, ", algorithm ", int(algorithm), ", heads ", H);
  check_attention_gradients<D>(arena, loss);
  CHECK(gradient_error(span_of(query), cspan_of(dquery), loss) < 1e-6);
  CHECK(gradient_error(span_of(memory), cspan_of(dmemory), loss) < 1e-6);
}

const std::string fixtures = GCRL_FIXTURE_DIR;

void check_close(std::span<const float> actual, std::span<const float> expected, const std::string& what) {
  REQUIRE(actual.size() == expected.size());
  float scale = 0;
  for (float e : expected) scale = std::max(scale, std::abs(e));
  float worst = 0;
  for (std::size_t i = 0; i < actual.size(); ++i)
    worst = std::max(worst, std::abs(actual[i] - expected[i]) / std::max(std::abs(expected[i]), 0.1f * scale));
  INFO(what, ": worst relative error ", worst);
  CHECK(worst <= 1e-5f);
}

template <int D>
Rows<float, D> rows_of(const std::vector<float>& values) {
  return Eigen::Map<const Rows<float, D>>(values.data(), Eigen::Index(values.size() / D), D);
}

template <int D, int H>
void check_golden(const std::string& file_name, AttentionAlgorithm algorithm) {
  auto file = SafetensorsFile::load(fixtures + "/" + file_name);
  using Attention = MultiHeadAttention<float, D, H>;
  ParameterArena<float> arena(Attention::arena_size);
  Attention attn(arena, "attn");
  commit_parameters(arena, stage_parameters(file, arena));
  attn.set_algorithm(algorithm);
  attn.set_flash_tiles(2, 3);
  const int batch = std::stoi(file.metadata("batch"));
  const bool cross = file.metadata("cross") == "1";
  std::vector<std::uint8_t> key_padding, boolean;
  if (file.contains("mask.key_padding")) key_padding = file.read_vector<std::uint8_t>("mask.key_padding");
  if (file.contains("mask.boolean")) boolean = file.read_vector<std::uint8_t>("mask.boolean");
  const bool causal = file.contains("mask.causal") && file.read_vector<std::int32_t>("mask.causal")[0] == 1;
  const AttentionMask mask{.causal = causal, .key_padding = key_padding, .boolean = boolean};
  const auto query = rows_of<D>(file.read_vector<float>("input.query"));
  const auto upstream = rows_of<D>(file.read_vector<float>("upstream"));
  typename Attention::Workspace ws;
  arena.zero_grad();
  INFO(file_name, ", algorithm ", int(algorithm));
  if (cross) {
    const auto memory = rows_of<D>(file.read_vector<float>("input.key_value"));
    const auto& y = attn.forward(query, memory, batch, mask, ws);
    check_close({y.data(), std::size_t(y.size())}, file.read_vector<float>("output"), "output");
    Rows<float, D> dquery, dmemory;
    attn.backward(query, memory, upstream, ws, &dquery, &dmemory);
    check_close({dquery.data(), std::size_t(dquery.size())}, file.read_vector<float>("grad.query"), "query gradient");
    check_close({dmemory.data(), std::size_t(dmemory.size())}, file.read_vector<float>("grad.key_value"),
                "key/value gradient");
  } else {
    const auto& y = attn.forward(query, batch, mask, ws);
    check_close({y.data(), std::size_t(y.size())}, file.read_vector<float>("output"), "output");
    Rows<float, D> dx;
    attn.backward(query, upstream, ws, &dx);
    check_close({dx.data(), std::size_t(dx.size())}, file.read_vector<float>("grad.query"), "input gradient");
  }
  for (const auto& tensor : arena.tensors())
    check_close(arena.grad_of(tensor), file.read_vector<float>("grad." + tensor.name), "gradient of " + tensor.name);
  file.require_all_consumed();
}

}  // namespace

TEST_CASE("attention kernels: transposing K or V, every width up to 20 and height up to 40, padded strides") {
  for (int rows = 1; rows <= 40; ++rows) {
    for (int cols = 1; cols <= 20; ++cols) {
      const int lds = cols + rows % 3, ldd = rows + 5;
      std::vector<float> src(std::size_t(rows) * std::size_t(lds)), dst(std::size_t(cols) * std::size_t(ldd), -1.0f);
      for (std::size_t i = 0; i < src.size(); ++i) src[i] = float(i) * 0.5f + 1.0f;
      nn::attention::detail::transpose(src.data(), rows, cols, lds, dst.data(), ldd);
      bool exact = true, untouched = true;
      for (int c = 0; c < cols; ++c) {
        for (int r = 0; r < rows; ++r) exact &= dst[std::size_t(c * ldd + r)] == src[std::size_t(r * lds + c)];
        for (int r = rows; r < ldd; ++r) untouched &= dst[std::size_t(c * ldd + r)] == -1.0f;
      }
      INFO("rows ", rows, ", cols ", cols);
      CHECK(exact);
      CHECK(untouched);
    }
  }
}

TEST_CASE("attention kernels: the product tiles equal the definition (narrow outputs, odd and long k, both layouts of A)") {
  Rng rng(5);
  for (const bool transposed : {false, true}) {
    for (int m = 1; m <= 30; ++m) {
      for (int n = 1; n <= 18; ++n) {
        for (const int k : {1, 2, 3, 4, 5, 7, 8, 26, 51, 130, 257}) {
          const int lda = (transposed ? m : k) + 3, ldb = n + 2, ldc = n + 1;
          std::vector<float> a(std::size_t((transposed ? k : m) * lda)), b(std::size_t(k * ldb));
          std::vector<float> c(std::size_t(m * ldc)), before;
          for (auto* v : {&a, &b, &c})
            for (float& x : *v) x = float(rng.normal());
          before = c;
          const float alpha = 0.75f, beta = (m + n) % 2 == 0 ? 0.0f : -0.5f;
          nn::attention::detail::product<float>(transposed ? Trans::Yes : Trans::No, m, n, k, alpha, a.data(), lda,
                                                b.data(), ldb, beta, c.data(), ldc);
          double worst = 0.0;
          bool untouched = true;
          for (int i = 0; i < m; ++i) {
            for (int j = 0; j < n; ++j) {
              double sum = 0.0;
              for (int p = 0; p < k; ++p)
                sum += double(transposed ? a[std::size_t(p * lda + i)] : a[std::size_t(i * lda + p)]) *
                       double(b[std::size_t(p * ldb + j)]);
              const double expected = alpha * sum + beta * double(before[std::size_t(i * ldc + j)]);
              worst = std::max(worst, std::abs(double(c[std::size_t(i * ldc + j)]) - expected));
            }
            untouched &= c[std::size_t(i * ldc + n)] == before[std::size_t(i * ldc + n)];
          }
          INFO("transposed ", transposed, ", m ", m, ", n ", n, ", k ", k);
          CHECK(worst < 1e-4 * std::sqrt(double(k)) * 4.0);
          CHECK(untouched);
        }
      }
    }
  }
}

TEST_CASE("attention kernels: Direct and Flash equal the definition under every mask") {
  Rng rng(21);
  SUBCASE("double, many small flash tiles, two heads") {
    const int batch = 3, heads = 2, dh = 4, tq = 7, tk = 9, ld = heads * dh + 3;  // padded rows
    std::vector<double> q(std::size_t(batch * tq * ld)), k(std::size_t(batch * tk * ld)), v(k.size());
    for (auto* data : {&q, &k, &v})
      for (auto& value : *data) value = rng.normal();
    for (const auto& mask_case : mask_cases(batch, tq, tk, rng)) {
      attention::Problem<double> problem{.batch = batch, .heads = heads, .head_dim = dh, .tq = tq, .tk = tk,
                                         .q = q.data(), .ldq = ld, .k = k.data(), .ldk = ld, .v = v.data(),
                                         .ldv = ld, .mask = mask_case.mask()};
      problem.query_tile = 2;
      problem.key_tile = 3;
      std::vector<double> expected(std::size_t(batch * tq * ld), 0.0);
      reference_attention(problem, expected.data(), ld);
      INFO("mask ", mask_case.name);
      CHECK(max_difference(run_forward(problem, AttentionAlgorithm::Direct, ld), expected) < 1e-13);
      CHECK(max_difference(run_forward(problem, AttentionAlgorithm::Flash, ld), expected) < 1e-13);
    }
  }
  SUBCASE("float, default tiles, long sequences (several real tiles)") {
    const int batch = 2, heads = 1, dh = 32, tq = 300, tk = 300, ld = dh;
    std::vector<float> q(std::size_t(batch * tq * ld)), k(q.size()), v(q.size());
    for (auto* data : {&q, &k, &v})
      for (auto& value : *data) value = float(rng.normal());
    for (const auto& mask_case : mask_cases(batch, tq, tk, rng)) {
      attention::Problem<float> problem{.batch = batch, .heads = heads, .head_dim = dh, .tq = tq, .tk = tk,
                                        .q = q.data(), .ldq = ld, .k = k.data(), .ldk = ld, .v = v.data(),
                                        .ldv = ld, .mask = mask_case.mask()};
      std::vector<float> expected(q.size(), 0.0f);
      reference_attention(problem, expected.data(), ld);
      INFO("mask ", mask_case.name);
      CHECK(max_difference(run_forward(problem, AttentionAlgorithm::Direct, ld), expected) < 2e-6);
      CHECK(max_difference(run_forward(problem, AttentionAlgorithm::Flash, ld), expected) < 2e-6);
    }
  }
}

TEST_CASE("attention kernels: Direct and Flash backward agree (float, default tiles, T = 200, with and without dropout)") {
  Rng rng(22);
  const int batch = 2, heads = 2, dh = 16, t = 200, ld = heads * dh;
  std::vector<float> q(std::size_t(batch * t * ld)), k(q.size()), v(q.size()), dout(q.size());
  for (auto* data : {&q, &k, &v, &dout})
    for (auto& value : *data) value = float(rng.normal());
  // Direct keeps the dropout bits in the saved weights' signs, Flash hashes them again.
  for (const double dropout : {0.0, 0.2})
  for (const auto& mask_case : mask_cases(batch, t, t, rng)) {
    attention::Problem<float> problem{.batch = batch, .heads = heads, .head_dim = dh, .tq = t, .tk = t,
                                      .q = q.data(), .ldq = ld, .k = k.data(), .ldk = ld, .v = v.data(),
                                      .ldv = ld, .mask = mask_case.mask(), .dropout = dropout, .dropout_seed = 77};
    std::vector<std::vector<float>> grads;
    for (auto algorithm : {AttentionAlgorithm::Direct, AttentionAlgorithm::Flash}) {
      std::vector<float> out(q.size()), saved(attention::saved_size(problem, algorithm));
      std::vector<float> scratch(std::size_t(attention::parts_for(problem.items())) *
                                 std::max(attention::forward_scratch(problem, algorithm),
                                          attention::backward_scratch(problem, algorithm)));
      attention::forward(problem, algorithm, out.data(), ld, saved.data(), scratch.data());
      std::vector<float> dq(q.size()), dk(q.size()), dv(q.size());
      attention::backward(problem, algorithm, out.data(), ld, saved.data(), dout.data(), ld, dq.data(), ld, dk.data(),
                          ld, dv.data(), ld, scratch.data());
      grads.push_back(dq);
      grads.push_back(dk);
      grads.push_back(dv);
    }
    INFO("mask ", mask_case.name, ", dropout ", dropout);
    for (int g = 0; g < 3; ++g) {
      float scale = 0;
      for (float value : grads[std::size_t(g)]) scale = std::max(scale, std::abs(value));
      CHECK(max_difference(grads[std::size_t(g)], grads[std::size_t(g + 3)]) < 1e-5 * scale);
    }
  }
}

TEST_CASE("MultiHeadAttention: torch's state_dict names and shapes") {
  ParameterArena<float> arena(MultiHeadAttention<float, 16, 4>::arena_size);
  MultiHeadAttention<float, 16, 4> attn(arena, "blocks.0.attn");
  const auto& tensors = arena.tensors();
  REQUIRE(tensors.size() == 4);
  CHECK(tensors[0].name == "blocks.0.attn.in_proj_weight");
  CHECK(tensors[0].shape == std::vector<std::int64_t>{48, 16});
  CHECK(tensors[1].name == "blocks.0.attn.in_proj_bias");
  CHECK(tensors[1].shape == std::vector<std::int64_t>{48});
  CHECK(tensors[2].name == "blocks.0.attn.out_proj.weight");
  CHECK(tensors[2].shape == std::vector<std::int64_t>{16, 16});
  CHECK(tensors[3].name == "blocks.0.attn.out_proj.bias");
  CHECK(tensors[3].shape == std::vector<std::int64_t>{16});
  CHECK(arena.parameter_count() == 4 * 16 * 16 + 4 * 16);
  // A mask or a batch that does not fit the input is refused with the sizes named.
  Rows<float, 16> x = Rows<float, 16>::Zero(6, 16);
  MultiHeadAttention<float, 16, 4>::Workspace ws;
  const std::vector<std::uint8_t> padding(5, 0);
  CHECK_THROWS_WITH_AS(attn.forward(x, 2, AttentionMask{.key_padding = padding}, ws),
                       doctest::Contains("2 sequences of 3 queries and 3 keys"), Error);
  CHECK_THROWS_AS(attn.forward(x, 4, AttentionMask{}, ws), Error);
}

TEST_CASE("MultiHeadAttention: self-attention gradients match finite differences, every mask, both algorithms") {
  Rng rng(23);
  const int batch = 2, length = 7;
  for (const auto& mask_case : mask_cases(batch, length, length, rng)) {
    for (auto algorithm : {AttentionAlgorithm::Direct, AttentionAlgorithm::Flash}) {
      check_self_attention<8, 2>(mask_case, algorithm, batch, length, rng);
    }
  }
  check_self_attention<6, 1>(mask_cases(batch, length, length, rng)[1], AttentionAlgorithm::Direct, batch, length, rng);
}

TEST_CASE("MultiHeadAttention: cross-attention gradients match finite differences, every mask, both algorithms") {
  Rng rng(24);
  const int batch = 2, tq = 4, tk = 6;
  for (const auto& mask_case : mask_cases(batch, tq, tk, rng)) {
    for (auto algorithm : {AttentionAlgorithm::Direct, AttentionAlgorithm::Flash}) {
      check_cross_attention<8, 2>(mask_case, algorithm, batch, tq, tk, rng);
    }
  }
  // Gated fusion's shape: every state token attends to a single goal token.
  check_cross_attention<8, 1>(mask_cases(batch, 5, 1, rng)[0], AttentionAlgorithm::Auto, batch, 5, 1, rng);
}

TEST_CASE("MultiHeadAttention: dropout on the attention weights (training only, regenerated in backward)") {
  Rng rng(25);
  const int batch = 2, length = 6;
  const auto cases = mask_cases(batch, length, length, rng);
  for (auto algorithm : {AttentionAlgorithm::Direct, AttentionAlgorithm::Flash}) {
    check_self_attention<8, 2>(cases[0], algorithm, batch, length, rng, 0.3);
    check_self_attention<8, 2>(cases[5], algorithm, batch, length, rng, 0.3);
    check_cross_attention<8, 2>(mask_cases(batch, 3, 5, rng)[2], algorithm, batch, 3, 5, rng, 0.3);
  }
  // Both algorithms draw the same mask from the same seed; evaluation mode has no dropout.
  using Attention = MultiHeadAttention<double, 8, 2>;
  ParameterArena<double> arena(Attention::arena_size);
  Attention attn(arena, "attn", 0.3, Rng(5));
  attn.init_default(rng);
  auto x = random_rows<double, 8>(batch * length, rng);
  Attention::Workspace ws;
  const auto state = attn.rng().state();
  attn.set_algorithm(AttentionAlgorithm::Direct);
  const Rows<double, 8> direct = attn.forward(x, batch, AttentionMask{}, ws);
  attn.rng().set_state(state);
  attn.set_algorithm(AttentionAlgorithm::Flash);
  attn.set_flash_tiles(2, 4);
  const Rows<double, 8> flash = attn.forward(x, batch, AttentionMask{}, ws);
  CHECK((direct - flash).cwiseAbs().maxCoeff() < 1e-13);
  // ... also when key padding gathers the visible keys (the bits follow the keys' positions).
  std::vector<std::uint8_t> padding(std::size_t(batch) * length, 0);
  padding[1] = padding[4] = padding[std::size_t(length + 2)] = 1;
  const AttentionMask padded{.causal = true, .key_padding = padding};
  attn.rng().set_state(state);
  attn.set_algorithm(AttentionAlgorithm::Direct);
  const Rows<double, 8> direct_padded = attn.forward(x, batch, padded, ws);
  attn.rng().set_state(state);
  attn.set_algorithm(AttentionAlgorithm::Flash);
  const Rows<double, 8> flash_padded = attn.forward(x, batch, padded, ws);
  CHECK((direct_padded - flash_padded).cwiseAbs().maxCoeff() < 1e-13);
  attn.set_training(false);
  const Rows<double, 8> eval1 = attn.forward(x, batch, AttentionMask{}, ws);
  const Rows<double, 8> eval2 = attn.forward(x, batch, AttentionMask{}, ws);
  CHECK(eval1 == eval2);
  CHECK((eval1 - direct).cwiseAbs().maxCoeff() > 1e-3);
  // About p of the weights are dropped: with one query and all weights equal (zero scores),
  // the output is the mean of the kept values times 1/(1 − p).
  {
    const int tk = 4000;
    std::vector<float> q(8, 0.0f), k(std::size_t(tk) * 8, 0.0f), v(std::size_t(tk) * 8, 1.0f);
    attention::Problem<float> problem{.batch = 1, .heads = 1, .head_dim = 8, .tq = 1, .tk = tk, .q = q.data(),
                                      .ldq = 8, .k = k.data(), .ldk = 8, .v = v.data(), .ldv = 8};
    problem.dropout = 0.25;
    problem.dropout_seed = 1234;
    const auto out = run_forward(problem, AttentionAlgorithm::Flash, 8);
    CHECK(std::abs(out[0] - 1.0f) < 0.05f);  // kept fraction 0.75 ± 0.007, scaled by 1/0.75
    CHECK(out[0] != 1.0f);
  }
}

TEST_CASE("attention dropout: the vectorised mask is the scalar hash's, for any width and key layout") {
  const attention::detail::DropoutBits bits(0.3, 987654321);
  const int rows = 3, cols = 21, ld = 24, item = 5, i0 = 2, j0 = 7, tq = 9, tk = 40;
  std::vector<float> in(std::size_t(rows) * ld);
  std::vector<float> out(in.size(), -1.0f);
  std::vector<float> columns(static_cast<std::size_t>(cols));
  for (std::size_t i = 0; i < in.size(); ++i) in[i] = 0.5f + float(i);
  for (int c = 0; c < cols; ++c) columns[std::size_t(c)] = float(3 + 2 * c);  // compacted keys
  for (const float* layout : {static_cast<const float*>(nullptr), static_cast<const float*>(columns.data())}) {
    bits.apply(in.data(), ld, out.data(), ld, rows, cols, item, i0, j0, tq, tk, layout);
    int dropped = 0;
    for (int r = 0; r < rows; ++r)
      for (int c = 0; c < cols; ++c) {
        const std::uint64_t row = (std::uint64_t(item) * tq + std::uint64_t(i0 + r)) * tk;
        const std::uint64_t key = layout ? std::uint64_t(columns[std::size_t(c)]) : std::uint64_t(j0 + c);
        const float x = in[std::size_t(r * ld + c)];
        const float expected = bits.keep(row + key) ? x * float(bits.scale) : 0.0f;
        dropped += expected == 0.0f;
        CHECK(out[std::size_t(r * ld + c)] == expected);
      }
    CHECK(dropped > 5);
    CHECK(dropped < 35);
  }
}

#if defined(__AVX512F__)
// Rows of scores (row stride ld) with their own ends (0 … cols + 1) and a padding mask shared
// by all, as the grouped softmax steps see them.
struct ScoreRows {
  int rows, cols, ld = 72;
  std::vector<float> scores;
  std::vector<int> ends;
  std::vector<std::uint8_t> padding;
  ScoreRows(Rng& rng, int rows_, int cols_, bool padded) : rows(rows_), cols(cols_) {
    scores.resize(std::size_t(rows) * std::size_t(ld));
    for (auto& x : scores) x = float(rng.normal());
    for (int r = 0; r < rows; ++r) ends.push_back(int(rng.below(std::uint64_t(cols) + 2)));
    if (padded) {
      padding.resize(std::size_t(cols));
      for (auto& p : padding) p = rng.below(4) == 0 ? 1 : 0;
    }
  }
  const std::uint8_t* mask() const { return padding.empty() ? nullptr : padding.data(); }
  std::uint64_t hidden(int r) const {
    return attention::detail::hidden_columns(std::clamp(ends[std::size_t(r)], 0, cols), mask(), nullptr);
  }
  float* row(std::vector<float>& values, int r) const { return values.data() + std::size_t(r) * std::size_t(ld); }
};

TEST_CASE("attention softmax: the row maxima taken four rows at a time equal the row-by-row max, masking included") {
  Rng rng(31);
  for (int cols : {1, 2, 7, 16, 17, 26, 33, 48, 63, 64})
    for (int rows : {1, 2, 3, 4, 5, 6, 7, 9})
      for (bool padded : {false, true}) {
        const ScoreRows s(rng, rows, cols, padded);
        std::vector<float> together = s.scores, alone = s.scores, maxima(static_cast<std::size_t>(rows));
        attention::detail::masked_rows_max(together.data(), s.ld, rows, cols, [&](int r) { return s.hidden(r); },
                                           maxima.data());
        for (int r = 0; r < rows; ++r) {
          const float expected = attention::detail::mask_row_max(s.row(alone, r), cols, s.ends[std::size_t(r)], s.mask(), nullptr);
          CHECK(maxima[std::size_t(r)] == expected);
        }
        CHECK(together == alone);  // the same entries set to −∞, nothing past cols touched
      }
}

TEST_CASE("attention softmax: the one-pass softmax of narrow rows is bitwise the three-pass one") {
  Rng rng(32);
  int fully_hidden = 0;
  for (int cols = 1; cols <= 16; ++cols)
    for (int rows : {1, 2, 3, 4, 5, 6, 7, 9})
      for (bool padded : {false, true}) {
        ScoreRows s(rng, rows, cols, padded);
        for (int r = 0; r < rows; r += 3) s.scores[std::size_t(r) * std::size_t(s.ld)] *= 60.0f;  // large scores too
        std::vector<float> fused = s.scores, passes = s.scores, maxima(std::size_t(rows) + 1), sums(maxima.size());
        attention::detail::softmax_narrow_rows(fused.data(), s.ld, rows, cols, [&](int r) { return s.hidden(r); });
        for (int r = 0; r < rows; ++r)
          maxima[std::size_t(r)] = attention::detail::mask_row_max(s.row(passes, r), cols, s.ends[std::size_t(r)], s.mask(), nullptr);
        attention::detail::exp_rows(passes.data(), s.ld, rows, cols, maxima.data(), sums.data());
        for (int r = 0; r < rows; ++r) {
          if (sums[std::size_t(r)] == 0.0f) {
            ++fully_hidden;
          } else {
            attention::detail::scale_row(s.row(passes, r), cols, 1.0f / sums[std::size_t(r)]);
          }
        }
        CHECK(fused == passes);  // bitwise, hidden entries zero, nothing past cols touched
        for (int r = 0; r < rows; ++r) {
          float total = 0.0f;
          for (int c = 0; c < cols; ++c) total += s.row(fused, r)[c];
          CHECK((total == 0.0f || std::abs(total - 1.0f) < 1e-5f));
        }
      }
  CHECK(fully_hidden > 10);  // the all-hidden rows were exercised
}
#endif

TEST_CASE("attention masks: a hidden key or value changes nothing; causal never looks ahead") {
  Rng rng(26);
  using Attention = MultiHeadAttention<double, 8, 2>;
  ParameterArena<double> arena(Attention::arena_size);
  Attention attn(arena, "attn");
  attn.init_default(rng);
  const int batch = 2, tq = 5, tk = 9;
  for (auto algorithm : {AttentionAlgorithm::Direct, AttentionAlgorithm::Flash}) {
    attn.set_algorithm(algorithm);
    attn.set_flash_tiles(2, 3);
    INFO("algorithm ", int(algorithm));
    // Cross-attention with key padding: perturbing padded memory rows changes no output.
    std::vector<std::uint8_t> padding(std::size_t(batch) * tk, 0);
    for (int j : {1, 4, 5, 8}) padding[std::size_t(j)] = 1;
    for (int j : {0, 2, 3}) padding[std::size_t(tk + j)] = 1;
    std::vector<int> lengths{6, 3};
    for (const AttentionMask& mask : {AttentionMask{.key_padding = padding}, AttentionMask{.key_lengths = lengths}}) {
      auto query = random_rows<double, 8>(batch * tq, rng);
      auto memory = random_rows<double, 8>(batch * tk, rng);
      Attention::Workspace ws;
      const Rows<double, 8> before = attn.forward(query, memory, batch, mask, ws);
      for (int b = 0; b < batch; ++b)
        for (int j = 0; j < tk; ++j)
          if (mask.hidden(b, 0, j, tk)) memory.row(b * tk + j).setConstant(1e3 * (1 + j));
      const Rows<double, 8> after = attn.forward(query, memory, batch, mask, ws);
      CHECK(before == after);
      // ... and those rows get no gradient.
      Rows<double, 8> dquery, dmemory;
      attn.backward(query, memory, random_rows<double, 8>(batch * tq, rng), ws, &dquery, &dmemory);
      for (int b = 0; b < batch; ++b)
        for (int j = 0; j < tk; ++j)
          if (mask.hidden(b, 0, j, tk)) CHECK(dmemory.row(b * tk + j).cwiseAbs().maxCoeff() == 0.0);
    }
    // Causal self-attention: changing token j changes no output before j.
    const int length = 8;
    auto x = random_rows<double, 8>(batch * length, rng);
    Attention::Workspace ws;
    const Rows<double, 8> before = attn.forward(x, batch, AttentionMask{.causal = true}, ws);
    for (int j = 0; j < length; ++j) {
      Rows<double, 8> changed = x;
      changed.row(j).array() += 5.0;              // sequence 0
      changed.row(length + j).array() -= 3.0;     // sequence 1
      const Rows<double, 8> after = attn.forward(changed, batch, AttentionMask{.causal = true}, ws);
      for (int b = 0; b < batch; ++b)
        for (int i = 0; i < length; ++i) {
          const bool same = after.row(b * length + i) == before.row(b * length + i);
          if (i < j) CHECK(same);
          if (i >= j) CHECK(!same);
        }
    }
    // A boolean mask: a query's output ignores exactly the keys it hides.
    std::vector<std::uint8_t> hidden(std::size_t(length) * length, 0);
    for (int i = 0; i < length; ++i) hidden[std::size_t(i * length + (i + 3) % length)] = 1;
    const AttentionMask mask{.boolean = hidden};
    Attention::Workspace cross_ws;
    auto queries = random_rows<double, 8>(batch * length, rng);
    const Rows<double, 8> reference = attn.forward(queries, x, batch, mask, cross_ws);
    for (int j = 0; j < length; ++j) {
      Rows<double, 8> changed = x;
      changed.row(j).array() += 2.0;
      const Rows<double, 8> after = attn.forward(queries, changed, batch, mask, cross_ws);
      for (int i = 0; i < length; ++i) CHECK((after.row(i) == reference.row(i)) == (hidden[std::size_t(i * length + j)] != 0));
    }
  }
}

TEST_CASE("attention masks: a fully hidden query row outputs out_proj.bias and passes no gradient") {
  Rng rng(27);
  using Attention = MultiHeadAttention<double, 8, 2>;
  ParameterArena<double> arena(Attention::arena_size);
  Attention attn(arena, "attn");
  attn.init_default(rng);
  for (int i = 0; i < 8; ++i) attn.out_proj_bias[i] = rng.normal();
  const int batch = 2, length = 5;
  // Sequence 1 hides every key; in sequence 0 the boolean mask hides every key of query 2.
  std::vector<std::uint8_t> padding(std::size_t(batch) * length, 0);
  for (int j = 0; j < length; ++j) padding[std::size_t(length + j)] = 1;
  std::vector<std::uint8_t> boolean(std::size_t(length) * length, 0);
  for (int j = 0; j < length; ++j) boolean[std::size_t(2 * length + j)] = 1;
  const MaskCase mask_case("fully hidden rows", false, padding, {}, boolean);
  for (auto algorithm : {AttentionAlgorithm::Direct, AttentionAlgorithm::Flash}) {
    attn.set_algorithm(algorithm);
    attn.set_flash_tiles(2, 2);
    INFO("algorithm ", int(algorithm));
    auto x = random_rows<double, 8>(batch * length, rng);
    Attention::Workspace ws;
    const auto& y = attn.forward(x, batch, mask_case.mask(), ws);
    CHECK(y.allFinite());
    for (int row : {2, 5, 6, 7, 8, 9}) {
      CHECK(ws.context.row(row).cwiseAbs().maxCoeff() == 0.0);
      CHECK(y.row(row) == attn.out_proj_bias);
    }
    arena.zero_grad();
    Rows<double, 8> dx;
    auto r = random_rows<double, 8>(batch * length, rng);
    attn.backward(x, r, ws, &dx);
    CHECK(dx.allFinite());
    for (int row = length; row < 2 * length; ++row) CHECK(dx.row(row).cwiseAbs().maxCoeff() == 0.0);
    for (double g : arena.grads()) CHECK(std::isfinite(g));
    check_self_attention<8, 2>(mask_case, algorithm, batch, length, rng);
  }
}

TEST_CASE("attention: Flash memory grows linearly in T, Direct quadratically") {
  using Attention = MultiHeadAttention<float, 32, 1>;
  ParameterArena<float> arena(Attention::arena_size);
  Attention attn(arena, "attn");
  Rng rng(28);
  attn.init_default(rng);
  std::size_t flash[2], direct[2];
  for (int step = 0; step < 2; ++step) {
    const int length = step == 0 ? 256 : 1024;
    auto x = random_rows<float, 32>(length, rng);
    Attention::Workspace flash_ws, direct_ws;
    attn.set_algorithm(AttentionAlgorithm::Flash);
    attn.forward(x, 1, AttentionMask{.causal = true}, flash_ws);
    attn.set_algorithm(AttentionAlgorithm::Direct);
    attn.forward(x, 1, AttentionMask{.causal = true}, direct_ws);
    CHECK((flash_ws.output - direct_ws.output).cwiseAbs().maxCoeff() < 1e-5f);
    flash[step] = flash_ws.kernel_floats();
    direct[step] = direct_ws.kernel_floats();
  }
  CHECK(direct[1] >= 15 * direct[0]);  // ×16 for 4× T
  CHECK(flash[1] <= 4 * flash[0]);      // Kᵀ and the row statistics grow with T, the tiles not
  CHECK(flash[1] * 10 < direct[1]);
}

TEST_CASE("golden PyTorch: nn.MultiheadAttention (batch_first) outputs and gradients, both algorithms") {
  for (auto algorithm : {AttentionAlgorithm::Direct, AttentionAlgorithm::Flash}) {
    check_golden<8, 2>("mha_self_causal.safetensors", algorithm);
    check_golden<8, 1>("mha_self_padding.safetensors", algorithm);
    check_golden<8, 4>("mha_self_boolean.safetensors", algorithm);
    check_golden<8, 2>("mha_cross_padding.safetensors", algorithm);
    check_golden<8, 2>("mha_cross_causal_padding.safetensors", algorithm);
  }
}

TEST_CASE("MultiHeadAttention: two threads give bit-identical results (items split between threads)") {
  using Attention = MultiHeadAttention<float, 32, 4>;
  ParameterArena<float> arena(Attention::arena_size);
  Attention attn(arena, "attn", 0.1, Rng(7));
  Rng rng(29);
  attn.init_default(rng);
  const int batch = 6, length = 40;
  auto x = random_rows<float, 32>(batch * length, rng);
  auto dy = random_rows<float, 32>(batch * length, rng);
  std::vector<std::uint8_t> padding(std::size_t(batch) * length, 0);
  for (int b = 0; b < batch; ++b) padding[std::size_t(b * length + length - 1 - b)] = 1;
  const AttentionMask mask{.causal = true, .key_padding = padding};
  for (auto algorithm : {AttentionAlgorithm::Direct, AttentionAlgorithm::Flash}) {
    attn.set_algorithm(algorithm);
    attn.set_flash_tiles(8, 16);
    std::vector<float> grads[2];
    Rows<float, 32> outputs[2], dxs[2];
    for (int threads : {1, 2}) {
      set_num_threads(threads);
      const auto state = attn.rng().state();
      Attention::Workspace ws;
      arena.zero_grad();
      outputs[threads - 1] = attn.forward(x, batch, mask, ws);
      attn.backward(x, dy, ws, &dxs[threads - 1]);
      grads[threads - 1].assign(arena.grads().begin(), arena.grads().end());
      attn.rng().set_state(state);
    }
    set_num_threads(1);
    INFO("algorithm ", int(algorithm));
    CHECK(outputs[0] == outputs[1]);
    CHECK(dxs[0] == dxs[1]);
    CHECK(grads[0] == grads[1]);
  }
}
