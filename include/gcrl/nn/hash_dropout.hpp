// Dropout whose mask is a hash, not a stored array: element i of a forward is kept when a
// 32-bit hash of (seed, i) is ≥ p·2³², and scaled by 1/(1 − p) (inverted dropout, as
// nn.Dropout). The layer draws one seed per training forward from its own gcrl::Rng, and
// the backward regenerates the same mask from it, so nothing of B × D is written or read back
// and the loop vectorises (16 hashes per AVX-512 instruction). Evaluation mode, or p = 0, is
// the identity. The transformer blocks use it for their residual and feed-forward dropout.
#pragma once

#include <cassert>
#include <cstdint>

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
    for (std::size_t i = 0; i < n; ++i) {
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
