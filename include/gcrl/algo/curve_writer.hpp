// Writes one CSV row per evaluation:
// step,success_ratio,final_distance,loss,wall_seconds,action_entropy,top_action_share,
// goal_sensitivity,batch_distinct_actions,batch_top_action_share. On a resumed run it keeps
// the rows up to the checkpoint's step (csv_file.hpp); rows of a run begun before a column
// existed keep it empty.
#pragma once

#include <cstdint>
#include <filesystem>

#include "gcrl/algo/csv_file.hpp"
#include "gcrl/algo/training_events.hpp"

namespace gcrl::algo {

class CurveWriter {
 public:
  static constexpr const char* header =
      "step,success_ratio,final_distance,loss,wall_seconds,action_entropy,top_action_share,goal_sensitivity,"
      "batch_distinct_actions,batch_top_action_share";

  // resume_step < 0: a fresh file. Otherwise rows with step <= resume_step are kept.
  explicit CurveWriter(const std::filesystem::path& path, std::int64_t resume_step = -1)
      : file_(path, header, resume_step) {}

  template <class State>
  void on_evaluation(const EvaluationEvent& event, const State&) {
    file_.row("%lld,%.6f,%.6f,%.6f,%.3f,%.6f,%.6f,%.6f,%.4f,%.6f", static_cast<long long>(event.step),
              event.result.success_ratio, event.result.final_distance, event.loss, event.wall_seconds,
              event.result.action_entropy, event.result.top_action_share, event.result.goal_sensitivity,
              event.batch_distinct_actions, event.batch_top_action_share);
  }

 private:
  CsvFile file_;
};

}  // namespace gcrl::algo
