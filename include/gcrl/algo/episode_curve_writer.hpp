// Writes one CSV row per PPO update: step,success_ratio,episode_return,wall_seconds
// (success and return over the training episodes that ended in the update's rollout).
#pragma once

#include <filesystem>

#include "gcrl/algo/csv_file.hpp"
#include "gcrl/algo/ppo.hpp"

namespace gcrl::algo {

class EpisodeCurveWriter {
 public:
  static constexpr const char* header = "step,success_ratio,episode_return,wall_seconds";

  explicit EpisodeCurveWriter(const std::filesystem::path& path) : file_(path, header) {}

  void on_update(const ppo::UpdateEvent& event) {
    file_.row("%lld,%.6f,%.6f,%.3f", static_cast<long long>(event.step), event.success_ratio, event.episode_return,
              event.wall_seconds);
  }

 private:
  CsvFile file_;
};

}  // namespace gcrl::algo
