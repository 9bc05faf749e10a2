// Writes one CSV row per evaluation:
// step,success_ratio,final_distance,loss,wall_seconds,action_entropy,top_action_share.
// On a resumed run it keeps the rows up to the checkpoint's step and drops any written
// after it (they belonged to the interrupted session and will be written again).
#pragma once

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "gcrl/algo/training_events.hpp"
#include "gcrl/core/error.hpp"

namespace gcrl::algo {

class CurveWriter {
 public:
  static constexpr const char* header =
      "step,success_ratio,final_distance,loss,wall_seconds,action_entropy,top_action_share";

  // resume_step < 0: a fresh file. Otherwise rows with step <= resume_step are kept.
  explicit CurveWriter(std::filesystem::path path, std::int64_t resume_step = -1) : path_(std::move(path)) {
    std::vector<std::string> kept;
    if (resume_step >= 0) {
      std::ifstream in(path_);
      std::string line;
      std::getline(in, line);  // header
      while (std::getline(in, line)) {
        if (line.empty()) continue;
        if (std::stoll(line.substr(0, line.find(','))) <= resume_step) kept.push_back(line);
      }
    }
    out_ = std::fopen(path_.c_str(), "w");
    if (!out_) throw Error("cannot open '" + path_.string() + "' for writing");
    std::fprintf(out_, "%s\n", header);
    for (const auto& line : kept) std::fprintf(out_, "%s\n", line.c_str());
    std::fflush(out_);
  }
  CurveWriter(const CurveWriter&) = delete;
  CurveWriter& operator=(const CurveWriter&) = delete;
  ~CurveWriter() {
    if (out_) std::fclose(out_);
  }

  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State&) {
    std::fprintf(out_, "%lld,%.6f,%.6f,%.6f,%.3f,%.6f,%.6f\n", static_cast<long long>(event.step),
                 event.result.success_ratio, event.result.final_distance, event.loss, event.wall_seconds,
                 event.result.action_entropy, event.result.top_action_share);
    std::fflush(out_);
  }

 private:
  std::filesystem::path path_;
  std::FILE* out_ = nullptr;
};

}  // namespace gcrl::algo
