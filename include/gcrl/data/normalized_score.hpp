// D4RL's normalised score: 100 · (R − random) / (expert − random), R an undiscounted episode
// return (D4RL's get_normalized_score returns the fraction; papers, and this, multiply by 100).
//
// D4RL's reference returns for its gym-mujoco tasks (v1/v2 reuse v0's; table in
// decision_transformer_d4rl_mujoco.md §2.1) are looked up by name. gcrl's own ports of these
// environments are not D4RL's physics, so their scores must be normalised with references
// measured on the port: pass them as a ReferenceScores.
#pragma once

#include <array>
#include <cmath>
#include <string>
#include <string_view>

#include "gcrl/core/error.hpp"

namespace gcrl::data {

struct ReferenceScores {
  double random = 0;  // the return of a random policy (D4RL's REF_MIN_SCORE)
  double expert = 0;  // the return of an expert policy (D4RL's REF_MAX_SCORE)
};

struct NamedReferenceScores {
  std::string_view name;
  ReferenceScores scores;
};

inline constexpr std::array<NamedReferenceScores, 3> d4rl_reference_table{{
    {"hopper", {-20.272305, 3234.3}},
    {"halfcheetah", {-280.178953, 12135.0}},
    {"walker2d", {1.629008, 4592.3}},
}};

// "hopper", or any D4RL dataset id of it ("hopper-medium-replay-v2"): the name before the
// first '-'. Unknown names are refused, listing the known ones.
inline ReferenceScores d4rl_reference_scores(std::string_view name) {
  const std::string_view env = name.substr(0, name.find('-'));
  for (const auto& entry : d4rl_reference_table)
    if (entry.name == env) return entry.scores;
  std::string known;
  for (const auto& entry : d4rl_reference_table) known += (known.empty() ? "" : ", ") + std::string(entry.name);
  throw Error("no D4RL reference scores for \"" + std::string(name) + "\" (known: " + known + ")");
}

inline double normalized_score(double episode_return, ReferenceScores reference) {
  if (!std::isfinite(reference.random) || !std::isfinite(reference.expert) || reference.expert == reference.random)
    throw Error("normalized_score: reference scores must be finite and distinct, found random " +
                std::to_string(reference.random) + ", expert " + std::to_string(reference.expert));
  return 100.0 * (episode_return - reference.random) / (reference.expert - reference.random);
}

inline double normalized_score(double episode_return, std::string_view d4rl_name) {
  return normalized_score(episode_return, d4rl_reference_scores(d4rl_name));
}

}  // namespace gcrl::data
