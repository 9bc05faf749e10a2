// Writes one CSV row per PPO update: step,success_ratio,episode_return,wall_seconds
// (success and return over the training episodes that ended in the update's rollout).
#pragma once

#include <cstdio>
#include <filesystem>
#include <string>

#include "gcrl/algo/ppo.hpp"
#include "gcrl/core/error.hpp"

namespace gcrl::algo {

class EpisodeCurveWriter {
 public:
  static constexpr const char* header = "step,success_ratio,episode_return,wall_seconds";

  explicit EpisodeCurveWriter(const std::filesystem::path& path) : out_(std::fopen(path.c_str(), "w")) {
    if (!out_) throw Error("cannot open '" + path.string() + "' for writing");
    std::fprintf(out_, "%s\n", header);
    std::fflush(out_);
  }
  EpisodeCurveWriter(const EpisodeCurveWriter&) = delete;
  EpisodeCurveWriter& operator=(const EpisodeCurveWriter&) = delete;
  ~EpisodeCurveWriter() { std::fclose(out_); }

  void on_update(const ppo::UpdateEvent& event) {
    std::fprintf(out_, "%lld,%.6f,%.6f,%.3f\n", static_cast<long long>(event.step), event.success_ratio,
                 event.episode_return, event.wall_seconds);
    std::fflush(out_);
  }

 private:
  std::FILE* out_;
};

}  // namespace gcrl::algo
