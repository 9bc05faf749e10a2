// Opt-in reduced-precision inference for batch-1 acting: a bf16 copy of a ReLU Mlp's
// weights, used only where the caller asks for it. Training and MlpPolicy::logits stay fp32.
//
// Why: at batch 1 a forward pass reads every weight once, so its time is the weights' bytes
// over the L2 bandwidth: ~667 KB of fp32 for a (8|16)→400→400→9 policy is ~3 µs at best,
// bf16 halves that. Each weight and each layer input is rounded to bf16 (8-bit mantissa,
// round to nearest even); products are summed in fp32 (AVX512_BF16 `vdpbf16ps`), biases
// stay fp32. The logits then differ from fp32 by roughly 2⁻⁸ of their scale; a greedy
// action can flip where two logits are that close (tests/nn/test_layers.cpp bounds both).
//
// The copy is a snapshot: call sync() after the weights change (after each training step,
// or at least before acting), else it acts with stale weights. sync() allocates nothing.
// Without AVX512_BF16 the same rounded arithmetic runs as plain loops (correct, slow).
#pragma once

#include <algorithm>
#include <array>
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

namespace detail {
// fp32 → bf16, round to nearest even (what vcvtneps2bf16 does); NaN stays NaN.
inline std::uint16_t to_bf16(float x) noexcept {
  std::uint32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  if ((bits & 0x7FFFFFFFu) > 0x7F800000u) return std::uint16_t(bits >> 16 | 0x40);
  bits += 0x7FFFu + (bits >> 16 & 1u);
  return std::uint16_t(bits >> 16);
}
inline float from_bf16(std::uint16_t x) noexcept {
  const std::uint32_t bits = std::uint32_t(x) << 16;
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}
}  // namespace detail

template <class Network>
class Bf16Mlp;

// Mlp<float, ReLU, In, H..., Out>: hidden layers ReLU, the last linear.
template <int... Widths>
class Bf16Mlp<Mlp<float, ReLU, Widths...>> {
  using Network = Mlp<float, ReLU, Widths...>;
  static constexpr std::size_t layers = Network::num_layers;
  static constexpr std::array<int, layers + 1> widths{Widths...};
  using Layout = GemvLayout<2>;  // inputs in pairs: vdpbf16ps sums two per lane
  static constexpr int pad(int n, int to) { return Layout::pad(n, to); }
  // Layer l: outputs padded to blocks of 16 (zero rows), inputs to pairs (a zero column).
  static constexpr int blocks(std::size_t l) { return Layout::blocks(widths[l + 1]); }
  static constexpr int pairs(std::size_t l) { return Layout::runs(widths[l]); }
  static constexpr std::size_t weight_at(std::size_t l) {
    std::size_t at = 0;
    for (std::size_t i = 0; i < l; ++i) at += Layout::elements(widths[i + 1], widths[i]);
    return at;
  }
  static constexpr std::size_t bias_at(std::size_t l) {
    std::size_t at = 0;
    for (std::size_t i = 0; i < l; ++i) at += std::size_t(blocks(i)) * 16;
    return at;
  }
  static constexpr int max_input = [] {
    int m = 0;
    for (int w : widths) m = std::max(m, pad(w, 32));
    return m;
  }();
  static constexpr int group_size(int blocks_left) { return Layout::group_size(blocks_left); }
  static constexpr std::size_t at(int total_blocks, int pair_count, int j, int p) {
    return Layout::at(total_blocks, pair_count, j, p);
  }

 public:
  static constexpr int in_features = widths.front();
  static constexpr int out_features = widths.back();

  explicit Bf16Mlp(const Network& network)
      : weights_(new (std::align_val_t{64}) std::uint16_t[weight_at(layers)]),
        biases_(new (std::align_val_t{64}) float[bias_at(layers)]) {
    sync(network);
  }

  // Copies (rounds) the network's current weights; the padding is zero.
  void sync(const Network& network) noexcept {
    [&]<std::size_t... L>(std::index_sequence<L...>) { (sync_layer<L>(network), ...); }
    (std::make_index_sequence<layers>{});
  }

  // x: in_features floats → out_features logits (valid until the next call).
  const float* forward(const float* x) noexcept {
    std::uint16_t* input = input_[0].data();
    for (int i = 0; i < in_features; ++i) input[i] = detail::to_bf16(x[i]);
    if constexpr (in_features % 2 == 1) input[in_features] = 0;  // the odd input's pair
    [&]<std::size_t... L>(std::index_sequence<L...>) { (forward_layer<L>(), ...); }
    (std::make_index_sequence<layers>{});
    return output_.data();
  }

 private:
  template <std::size_t L>
  void sync_layer(const Network& network) noexcept {
    constexpr int in = widths[L], out = widths[L + 1];
    const auto& layer = network.template layer<L>();
    std::uint16_t* w = weights_.get() + weight_at(L);
    float* b = biases_.get() + bias_at(L);
    for (int j = 0; j < blocks(L) * 16; ++j) {
      for (int p = 0; p < pairs(L) * 2; ++p) {
        w[at(blocks(L), pairs(L), j, p)] = j < out && p < in ? detail::to_bf16(layer.weight(j, p)) : 0;
      }
      b[j] = j < out ? layer.bias[j] : 0.0f;
    }
  }

#if defined(__AVX512BF16__) && defined(__AVX512VL__)
  // y[0 : 16·NB] = act(W·x + b) for one group; S input pairs in flight per step so that
  // 16 accumulators hide the instruction's latency.
  template <int NB, bool Relu, int Pairs>
  static void group(const std::uint16_t* w, const std::uint16_t* x, const float* bias,
                    float* y_out, std::uint16_t* y_next) noexcept {
    constexpr int S = 16 / NB;
    __m512 acc[S][NB];
#pragma GCC unroll 16
    for (int s = 0; s < S; ++s) {
#pragma GCC unroll 16
      for (int b = 0; b < NB; ++b) acc[s][b] = _mm512_setzero_ps();
    }
    auto pair_at = [x](int q) {
      std::int32_t two;
      std::memcpy(&two, x + 2 * q, sizeof two);
      return (__m512bh)_mm512_set1_epi32(two);
    };
    constexpr int whole = Pairs / S * S;
    for (int q = 0; q < whole; q += S) {
#pragma GCC unroll 16
      for (int s = 0; s < S; ++s) {
        const __m512bh xv = pair_at(q + s);
#pragma GCC unroll 16
        for (int b = 0; b < NB; ++b) {
          acc[s][b] = _mm512_dpbf16_ps(acc[s][b], (__m512bh)_mm512_load_si512(w + ((q + s) * NB + b) * 32), xv);
        }
      }
    }
#pragma GCC unroll 16
    for (int s = 0; s < Pairs - whole; ++s) {  // the last pairs, one accumulator set each
      const __m512bh xv = pair_at(whole + s);
#pragma GCC unroll 16
      for (int b = 0; b < NB; ++b) {
        acc[s][b] = _mm512_dpbf16_ps(acc[s][b], (__m512bh)_mm512_load_si512(w + ((whole + s) * NB + b) * 32), xv);
      }
    }
#pragma GCC unroll 16
    for (int b = 0; b < NB; ++b) {
      __m512 y = _mm512_load_ps(bias + 16 * b);
#pragma GCC unroll 16
      for (int s = 0; s < S; ++s) y = _mm512_add_ps(y, acc[s][b]);
      if constexpr (Relu) {
        // The padding rows have zero weights and bias: their outputs are zero too.
        y = _mm512_maskz_max_ps(0xFFFF, y, _mm512_setzero_ps());  // (maskz: GCC 12 warns on the unmasked form, see gemm.hpp)
        _mm256_store_si256(reinterpret_cast<__m256i*>(y_next + 16 * b), (__m256i)_mm512_cvtneps_pbh(y));
      } else {
        _mm512_store_ps(y_out + 16 * b, y);
      }
    }
  }
#endif

  // input_[L % 2] (bf16) → input_[(L + 1) % 2], or output_ for the last layer.
  template <std::size_t L>
  void forward_layer() noexcept {
    constexpr int total = blocks(L), pair_count = pairs(L);
    constexpr bool relu = L + 1 < layers;
    const std::uint16_t* w = weights_.get() + weight_at(L);
    const float* bias = biases_.get() + bias_at(L);
    const std::uint16_t* x = input_[L % 2].data();
    std::uint16_t* next = input_[(L + 1) % 2].data();
#if defined(__AVX512BF16__) && defined(__AVX512VL__)
    for (int b0 = 0; b0 < total;) {
      const int size = group_size(total - b0);
      const std::uint16_t* wg = w + std::size_t(b0) * pair_count * 32;
      float* y = relu ? nullptr : output_.data() + 16 * b0;
      std::uint16_t* yn = next + 16 * b0;
      switch (size) {
        case 8: group<8, relu, pair_count>(wg, x, bias + 16 * b0, y, yn); break;
        case 4: group<4, relu, pair_count>(wg, x, bias + 16 * b0, y, yn); break;
        case 2: group<2, relu, pair_count>(wg, x, bias + 16 * b0, y, yn); break;
        default: group<1, relu, pair_count>(wg, x, bias + 16 * b0, y, yn); break;
      }
      b0 += size;
    }
#else
    for (int j = 0; j < total * 16; ++j) {
      float sum = 0.0f;
      for (int p = 0; p < pair_count * 2; ++p) sum += detail::from_bf16(w[at(total, pair_count, j, p)]) * detail::from_bf16(x[p]);
      const float y = sum + bias[j];
      if constexpr (relu) {
        next[j] = detail::to_bf16(std::max(y, 0.0f));
      } else {
        output_[j] = y;
      }
    }
#endif
  }

  struct AlignedDelete {
    void operator()(std::uint16_t* p) const noexcept { ::operator delete[](p, std::align_val_t{64}); }
    void operator()(float* p) const noexcept { ::operator delete[](p, std::align_val_t{64}); }
  };
  std::unique_ptr<std::uint16_t[], AlignedDelete> weights_;
  std::unique_ptr<float[], AlignedDelete> biases_;
  alignas(64) std::array<std::array<std::uint16_t, max_input>, 2> input_{};
  alignas(64) std::array<float, pad(out_features, 16)> output_{};  // (the last layer's)
};

// Acting for an MlpPolicy from a bf16 copy of its network (acting_copy.hpp).
template <class Policy>
using Bf16Actor = ActingCopy<Policy, Bf16Mlp<typename Policy::Network>>;

}  // namespace gcrl::nn
