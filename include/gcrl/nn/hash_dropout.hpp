// Dropout whose mask is a hash, not a stored array: element i of a forward is kept when a
// 32-bit hash of (seed, i) is ≥ p·2³², and scaled by 1/(1 − p) (inverted dropout, as
// nn.Dropout). The layer draws one seed per training forward from its own gcrl::Rng, and
// the backward regenerates the same mask from it, so nothing of B × D is written or read back
// and the loop vectorises (16 hashes per AVX-512 instruction). Evaluation mode, or p = 0, is
// the identity. The transformer blocks use it for their residual and feed-forward dropout.
#pragma once

#include <cassert>
#include <cstdint>
#include <type_traits>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl::nn {

class HashDropout {
 public:
  // What one forward drew: its seed, and whether it dropped anything at all.
  struct Mask {
    std::uint32_t seed = 0;
    bool active = false;
  };

  explicit HashDropout(double probability, Rng rng = Rng(0))
      : probability_(probability), rng_(rng),
        threshold_(probability >= 1.0 ? 0xFFFFFFFFu : std::uint32_t(probability * 4294967296.0 + 0.5)),
        scale_(probability < 1.0 ? 1.0 / (1.0 - probability) : 0.0) {
    assert(probability >= 0.0 && probability < 1.0);
  }

  void set_training(bool training) { training_ = training; }
  bool training() const { return training_; }
  double probability() const { return probability_; }
  Rng& rng() { return rng_; }

  // A new mask for this forward (inactive in evaluation mode or with p = 0).
  Mask draw() {
    Mask mask;
    mask.active = training_ && probability_ > 0.0;
    if (mask.active) mask.seed = std::uint32_t(rng_() >> 32);
    return mask;
  }

  // The keep/drop hash of element i (murmur3's finaliser of a Weyl sequence).
  static std::uint32_t hash(std::uint32_t seed, std::uint32_t i) noexcept {
    std::uint32_t z = i * 0x9E3779B9u + seed;
    z ^= z >> 16;
    z *= 0x85EBCA6Bu;
    z ^= z >> 13;
    z *= 0xC2B2AE35u;
    z ^= z >> 16;
    return z;
  }

  // y[i] = x[i]·mask[i] over n elements (y may be x); with `add`, y[i] += x[i]·mask[i].
  template <bool Add, class S>
  void apply(const Mask& mask, const S* x, S* y, std::size_t n) const noexcept {
    assert(mask.active);
    const S scale = S(scale_);
    const std::uint32_t seed = mask.seed, threshold = threshold_;
    std::size_t i = 0;
#if defined(__AVX512F__)
    if constexpr (std::is_same_v<S, float>) {
      // hash() on 16 positions at once, the Weyl term stepped by addition (the compiler's loop
      // widened the index to 64 bits and multiplied it anew).
      const __m512i lanes = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
      __m512i weyl = _mm512_add_epi32(_mm512_mullo_epi32(lanes, _mm512_set1_epi32(int(0x9E3779B9u))),
                                      _mm512_set1_epi32(int(seed)));
      const __m512i step = _mm512_set1_epi32(int(16u * 0x9E3779B9u));
      const __m512i m1 = _mm512_set1_epi32(int(0x85EBCA6Bu)), m2 = _mm512_set1_epi32(int(0xC2B2AE35u));
      const __m512i bar = _mm512_set1_epi32(int(threshold));
      const __m512 scale_v = _mm512_set1_ps(scale);
      for (; i < n; i += 16) {
        const std::size_t left = n - i;
        const __mmask16 in = left >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << left) - 1u);
        __m512i z = _mm512_xor_si512(weyl, _mm512_srli_epi32(weyl, 16));
        z = _mm512_mullo_epi32(z, m1);
        z = _mm512_xor_si512(z, _mm512_srli_epi32(z, 13));
        z = _mm512_mullo_epi32(z, m2);
        z = _mm512_xor_si512(z, _mm512_srli_epi32(z, 16));
        const __mmask16 keep = in & _mm512_cmpge_epu32_mask(z, bar);
        __m512 kept = _mm512_maskz_mul_ps(keep, _mm512_maskz_loadu_ps(keep, x + i), scale_v);
        if constexpr (Add) kept = _mm512_add_ps(kept, _mm512_maskz_loadu_ps(in, y + i));
        _mm512_mask_storeu_ps(y + i, in, kept);
        weyl = _mm512_add_epi32(weyl, step);
      }
      return;
    }
#endif
    for (; i < n; ++i) {
      const S kept = hash(seed, std::uint32_t(i)) >= threshold ? x[i] * scale : S(0);
      if constexpr (Add) {
        y[i] += kept;
      } else {
        y[i] = kept;
      }
    }
  }

 private:
  double probability_;
  Rng rng_;
  std::uint32_t threshold_;
  double scale_;
  bool training_ = true;
};

}  // namespace gcrl::nn
