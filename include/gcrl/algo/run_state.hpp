// What every resumable training run (GCSL, SAC) keeps the same way: its wall clock over all its
// sessions, and its two random streams (collection, evaluation), saved in a checkpoint as the
// 2 × 4 tensor "rng" of their generator words.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <vector>

#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/safetensors.hpp"

namespace gcrl::algo {

class RunClock {
 public:
  double seconds_before = 0.0;  // of the earlier sessions of a resumed run

  double session_seconds() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - session_start_).count();
  }
  double wall_seconds() const { return seconds_before + session_seconds(); }

 private:
  std::chrono::steady_clock::time_point session_start_ = std::chrono::steady_clock::now();
};

inline void write_rngs(SafetensorsWriter& writer, const Rng& collection, const Rng& evaluation) {
  const auto& a = collection.state();
  const auto& b = evaluation.state();
  writer.add("rng", {2, 4}, std::vector<std::uint64_t>{a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3]});
}

// The two states written by write_rngs, for the caller to set once the rest of its checkpoint
// has been read (a refused checkpoint changes nothing).
inline std::array<Rng::State, 2> read_rngs(SafetensorsFile& file) {
  const auto words = file.read_vector<std::uint64_t>("rng");
  if (words.size() != 8) throw Error(file.path() + ": malformed run state: 'rng' must hold 2 × 4 words");
  return {Rng::State{words[0], words[1], words[2], words[3]}, Rng::State{words[4], words[5], words[6], words[7]}};
}

}  // namespace gcrl::algo
