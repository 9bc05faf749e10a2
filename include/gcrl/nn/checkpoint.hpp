// Model checkpoints: every tensor of a parameter arena by its name, in safetensors.
// Loading checks the dtype and shape of every tensor and that the file holds no tensor
// the model lacks, so a checkpoint of another model is refused with the tensor named.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/safetensors.hpp"

namespace gcrl::nn {

template <class S>
void write_parameters(SafetensorsWriter& writer, const ParameterArena<S>& arena, const std::string& prefix = "") {
  for (const auto& tensor : arena.tensors()) writer.add(prefix + tensor.name, tensor.shape, arena.value_of(tensor));
}

// Reads every tensor of the arena into a copy of its values, checking each one; the
// arena itself is untouched, so a failed load loses nothing. Commit with commit_parameters.
template <class S>
std::vector<S> stage_parameters(SafetensorsFile& file, const ParameterArena<S>& arena, const std::string& prefix = "") {
  std::vector<S> staged(arena.values().begin(), arena.values().end());
  for (const auto& tensor : arena.tensors()) {
    if (!file.contains(prefix + tensor.name))
      throw Error(file.path() + ": tensor '" + prefix + tensor.name + "' of shape " + shape_string(tensor.shape) +
                  " is missing: is this a checkpoint of another model?");
    file.read(prefix + tensor.name, tensor.shape, std::span<S>(staged.data() + tensor.offset, tensor.size));
  }
  return staged;
}

template <class S>
void commit_parameters(ParameterArena<S>& arena, const std::vector<S>& staged) {
  if (staged.size() != arena.values().size()) throw Error("staged parameters do not match the arena");
  std::copy(staged.begin(), staged.end(), arena.values().begin());
}

// Any model with `parameters()` returning its ParameterArena.
template <class Model>
void save_weights(const std::filesystem::path& path, const Model& model) {
  SafetensorsWriter writer;
  write_parameters(writer, model.parameters());
  writer.save(path);
}

template <class Model>
void load_weights(const std::filesystem::path& path, Model& model) {
  auto file = SafetensorsFile::load(path);
  auto staged = stage_parameters(file, model.parameters());
  file.require_all_consumed();
  commit_parameters(model.parameters(), staged);
}

}  // namespace gcrl::nn
