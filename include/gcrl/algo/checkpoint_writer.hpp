// An observer that saves the whole training run (through the state's save(), which writes
// a temporary file and renames it) after every evaluation, so an interrupted run resumes
// from its last evaluation and never finds a half-written checkpoint.
#pragma once

#include <filesystem>

#include "gcrl/algo/training_events.hpp"

namespace gcrl::algo {

class CheckpointWriter {
 public:
  explicit CheckpointWriter(std::filesystem::path path) : path_(std::move(path)) {}
  template <class State>
  void on_evaluation(const EvaluationEvent&, const State& state) {
    state.save(path_);
  }

 private:
  std::filesystem::path path_;
};

}  // namespace gcrl::algo
