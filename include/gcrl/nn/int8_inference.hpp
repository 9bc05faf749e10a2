// Opt-in int8 inference for batch-1 acting: an int8 copy of a ReLU Mlp's weights, used only
// where the caller asks for it (Int8Actor). Training and MlpPolicy::logits stay fp32.
//
// Why: a batch-1 forward pass reads every weight once, so its time is the weights' bytes over
// the L2 bandwidth (bf16_inference.hpp). int8 weights are a quarter of fp32's bytes and half
// of bf16's.
//
// Arithmetic. Layer 0, whose inputs (observation and goal) are signed and few, stays fp32.
// Every later layer takes the previous layer's ReLU output h ≥ 0 quantised per call to u8 with
// one scale, s_h = max(h) / 255, and int8 weights with one scale per output row,
// s_j = max_i |W_ji| / 127, both rounded to nearest. vpdpbusd (AVX512_VNNI) adds four u8·s8
// products per lane into int32 sums, which are exact (at most 255·127·width, far below 2³¹),
// and the output is sum_j · s_h · s_j + b_j in fp32. The logits differ from fp32 by about 1%
// of their scale; a greedy action can flip where two logits are closer than that
// (tests/nn/test_layers.cpp bounds both).
//
// Without AVX512_VNNI the same integer arithmetic runs as plain loops (same results, slow).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <new>
#include <utility>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "gcrl/nn/acting_copy.hpp"
#include "gcrl/nn/activations.hpp"
#include "gcrl/nn/gemv_layout.hpp"
#include "gcrl/nn/mlp.hpp"

namespace gcrl::nn {

template <class Network>
class Int8Mlp;

// Mlp<float, ReLU, In, H..., Out>: hidden layers ReLU, the last linear; at least one hidden.
template <int... Widths>
class Int8Mlp<Mlp<float, ReLU, Widths...>> {
  using Network = Mlp<float, ReLU, Widths...>;
  static constexpr std::size_t layers = Network::num_layers;
  static_assert(layers >= 2, "Int8Mlp: layer 0 stays fp32, so a hidden layer is needed");
  static constexpr std::array<int, layers + 1> widths{Widths...};
  using Layout = GemvLayout<4>;  // inputs in quads: vpdpbusd sums four per lane
  static constexpr int padded(int n) { return Layout::pad(n, 16); }
  // Quantised layers are 1 .. layers-1; their weights, scales and biases back to back.
  static constexpr std::size_t weight_at(std::size_t l) {
    std::size_t at = 0;
    for (std::size_t i = 1; i < l; ++i) at += Layout::elements(widths[i + 1], widths[i]);
    return at;
  }
  static constexpr std::size_t row_at(std::size_t l) {
    std::size_t at = 0;
    for (std::size_t i = 1; i < l; ++i) at += std::size_t(padded(widths[i + 1]));
    return at;
  }
  static constexpr int max_hidden = [] {
    int m = 0;
    for (std::size_t l = 1; l < layers; ++l) m = std::max(m, padded(widths[l]));
    return m;
  }();
  static constexpr int in_dim = widths[0];
  static constexpr int first_width = padded(widths[1]);

 public:
  static constexpr int in_features = widths.front();
  static constexpr int out_features = widths.back();

  explicit Int8Mlp(const Network& network)
      : weights_(new (std::align_val_t{64}) std::int8_t[weight_at(layers)]),
        scales_(new (std::align_val_t{64}) float[row_at(layers)]),
        biases_(new (std::align_val_t{64}) float[row_at(layers)]) {
    sync(network);
  }

  // Copies (quantises) the network's current weights; the padding is zero.
  void sync(const Network& network) noexcept {
    const auto& first = network.template layer<0>();
    for (int i = 0; i < in_dim; ++i)
      for (int j = 0; j < first_width; ++j) first_weight_[i][j] = j < widths[1] ? first.weight(j, i) : 0.0f;
    for (int j = 0; j < first_width; ++j) first_bias_[j] = j < widths[1] ? first.bias[j] : 0.0f;
    [&]<std::size_t... L>(std::index_sequence<L...>) { (sync_layer<L + 1>(network), ...); }
    (std::make_index_sequence<layers - 1>{});
  }

  // x: in_features floats → out_features logits (valid until the next call).
  const float* forward(const float* x) noexcept {
    alignas(64) std::array<float, first_width> h = first_bias_;
    for (int i = 0; i < in_dim; ++i) {
      const float xi = x[i];
      for (int j = 0; j < first_width; ++j) h[j] += xi * first_weight_[i][j];
    }
    for (int j = 0; j < first_width; ++j) h[j] = std::max(h[j], 0.0f);
    float input_scale = quantize(h.data(), first_width);
    [&]<std::size_t... L>(std::index_sequence<L...>) { ((input_scale = forward_layer<L + 1>(input_scale)), ...); }
    (std::make_index_sequence<layers - 1>{});
    return output_.data();
  }

 private:
  // h[0:n] ≥ 0 → input_ as u8, round to nearest; returns the scale s_h (0 when h is all zero).
  // n is a multiple of 16 and h 64-byte aligned (the padded widths of hidden_ and h).
  float quantize(const float* h, int n) noexcept {
#if defined(__AVX512F__)
    __m512 top_lanes = _mm512_setzero_ps();
    for (int i = 0; i < n; i += 16) top_lanes = _mm512_max_ps(top_lanes, _mm512_load_ps(h + i));
    const float top = _mm512_reduce_max_ps(top_lanes);
#else
    float top = 0.0f;
    for (int i = 0; i < n; ++i) top = std::max(top, h[i]);
#endif
    if (!(top > 0.0f)) {
      std::fill_n(input_.data(), n, std::uint8_t{0});
      return 0.0f;
    }
    const float inverse = 255.0f / top;
#if defined(__AVX512F__)
    // cvtps rounds to nearest even (the default MXCSR mode); cvtusepi32 saturates at 255.
    const __m512 factor = _mm512_set1_ps(inverse);
    for (int i = 0; i < n; i += 16) {
      const __m512i rounded = _mm512_cvtps_epi32(_mm512_mul_ps(_mm512_load_ps(h + i), factor));
      _mm_store_si128(reinterpret_cast<__m128i*>(input_.data() + i), _mm512_cvtusepi32_epi8(rounded));
    }
#else
    for (int i = 0; i < n; ++i) input_[i] = std::uint8_t(std::min(255.0f, std::nearbyint(h[i] * inverse)));
#endif
    return top / 255.0f;
  }

  template <std::size_t L>
  void sync_layer(const Network& network) noexcept {
    constexpr int in = widths[L], out = widths[L + 1];
    constexpr int total = Layout::blocks(out), runs = Layout::runs(in);
    const auto& layer = network.template layer<L>();
    std::int8_t* w = weights_.get() + weight_at(L);
    float* scale = scales_.get() + row_at(L);
    float* bias = biases_.get() + row_at(L);
    for (int j = 0; j < total * 16; ++j) {
      float top = 0.0f;
      if (j < out)
        for (int p = 0; p < in; ++p) top = std::max(top, std::abs(layer.weight(j, p)));
      const float inverse = top > 0.0f ? 127.0f / top : 0.0f;
      for (int p = 0; p < runs * 4; ++p) {
        const float q = j < out && p < in ? std::nearbyint(layer.weight(j, p) * inverse) : 0.0f;
        w[Layout::at(total, runs, j, p)] = std::int8_t(std::clamp(q, -127.0f, 127.0f));
      }
      scale[j] = top / 127.0f;
      bias[j] = j < out ? layer.bias[j] : 0.0f;
    }
  }

#if defined(__AVX512VNNI__)
  // y[0 : 16·NB] = sums · s_h · s_j + b_j for one group (ReLU on the hidden layers); S input
  // quads in flight per step so that 16 accumulators hide vpdpbusd's latency.
  template <int NB, bool Relu, int Runs>
  static void group(const std::int8_t* w, const std::uint8_t* x, const float* scale, const float* bias,
                    float input_scale, float* y) noexcept {
    constexpr int S = 16 / NB;
    __m512i acc[S][NB];
#pragma GCC unroll 16
    for (int s = 0; s < S; ++s) {
#pragma GCC unroll 16
      for (int b = 0; b < NB; ++b) acc[s][b] = _mm512_setzero_si512();
    }
    auto quad_at = [x](int q) {
      std::int32_t four;
      std::memcpy(&four, x + 4 * q, sizeof four);
      return _mm512_set1_epi32(four);
    };
    constexpr int whole = Runs / S * S;
    for (int q = 0; q < whole; q += S) {
#pragma GCC unroll 16
      for (int s = 0; s < S; ++s) {
        const __m512i xv = quad_at(q + s);
#pragma GCC unroll 16
        for (int b = 0; b < NB; ++b)
          acc[s][b] = _mm512_dpbusd_epi32(acc[s][b], xv, _mm512_load_si512(w + ((q + s) * NB + b) * 64));
      }
    }
#pragma GCC unroll 16
    for (int s = 0; s < Runs - whole; ++s) {  // the last quads, one accumulator set each
      const __m512i xv = quad_at(whole + s);
#pragma GCC unroll 16
      for (int b = 0; b < NB; ++b)
        acc[s][b] = _mm512_dpbusd_epi32(acc[s][b], xv, _mm512_load_si512(w + ((whole + s) * NB + b) * 64));
    }
    const __m512 hs = _mm512_set1_ps(input_scale);
#pragma GCC unroll 16
    for (int b = 0; b < NB; ++b) {
      __m512i sum = acc[0][b];
#pragma GCC unroll 16
      for (int s = 1; s < S; ++s) sum = _mm512_add_epi32(sum, acc[s][b]);
      const __m512 factor = _mm512_mul_ps(_mm512_load_ps(scale + 16 * b), hs);
      __m512 out = _mm512_fmadd_ps(_mm512_cvtepi32_ps(sum), factor, _mm512_load_ps(bias + 16 * b));
      // (maskz: GCC 12 warns on the unmasked form, see gemm.hpp)
      if constexpr (Relu) out = _mm512_maskz_max_ps(0xFFFF, out, _mm512_setzero_ps());
      _mm512_store_ps(y + 16 * b, out);
    }
  }
#endif

  // input_ (u8, scale s_h) → the next layer's input (quantised) or output_; returns the new scale.
  template <std::size_t L>
  float forward_layer(float input_scale) noexcept {
    constexpr int out = widths[L + 1];
    constexpr int total = Layout::blocks(out), runs = Layout::runs(widths[L]);
    constexpr bool relu = L + 1 < layers;
    const std::int8_t* w = weights_.get() + weight_at(L);
    const float* scale = scales_.get() + row_at(L);
    const float* bias = biases_.get() + row_at(L);
    float* y = relu ? hidden_.data() : output_.data();
#if defined(__AVX512VNNI__)
    for (int b0 = 0; b0 < total;) {
      const int size = Layout::group_size(total - b0);
      const std::int8_t* wg = w + std::size_t(b0) * runs * 64;
      const int j0 = 16 * b0;
      switch (size) {
        case 8: group<8, relu, runs>(wg, input_.data(), scale + j0, bias + j0, input_scale, y + j0); break;
        case 4: group<4, relu, runs>(wg, input_.data(), scale + j0, bias + j0, input_scale, y + j0); break;
        case 2: group<2, relu, runs>(wg, input_.data(), scale + j0, bias + j0, input_scale, y + j0); break;
        default: group<1, relu, runs>(wg, input_.data(), scale + j0, bias + j0, input_scale, y + j0); break;
      }
      b0 += size;
    }
#else
    for (int j = 0; j < total * 16; ++j) {
      std::int32_t sum = 0;
      for (int p = 0; p < runs * 4; ++p) sum += std::int32_t(input_[p]) * w[Layout::at(total, runs, j, p)];
      const float value = float(sum) * (scale[j] * input_scale) + bias[j];
      y[j] = relu ? std::max(value, 0.0f) : value;
    }
#endif
    if constexpr (relu) return quantize(hidden_.data(), total * 16);
    return 0.0f;
  }

  template <class T>
  struct AlignedDelete {
    void operator()(T* p) const noexcept { ::operator delete[](p, std::align_val_t{64}); }
  };
  std::unique_ptr<std::int8_t[], AlignedDelete<std::int8_t>> weights_;
  std::unique_ptr<float[], AlignedDelete<float>> scales_;
  std::unique_ptr<float[], AlignedDelete<float>> biases_;
  alignas(64) std::array<std::array<float, first_width>, in_dim> first_weight_{};  // W_0ᵀ, padded
  alignas(64) std::array<float, first_width> first_bias_{};
  alignas(64) std::array<float, max_hidden> hidden_{};
  alignas(64) std::array<std::uint8_t, max_hidden> input_{};
  alignas(64) std::array<float, padded(out_features)> output_{};  // (the last layer's)
};

// Acting for an MlpPolicy from an int8 copy of its network (acting_copy.hpp).
template <class Policy>
using Int8Actor = ActingCopy<Policy, Int8Mlp<typename Policy::Network>>;

}  // namespace gcrl::nn
