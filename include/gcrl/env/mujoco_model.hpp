// RAII helpers for MuJoCo 2.2: load an MJCF held in memory (a raw string literal in a
// header) through MuJoCo's virtual file system, share the compiled read-only mjModel
// between all instances of an environment type, and own one mjData per instance.
//
// Typical use inside an environment:
//   static const ModelHandle& model() {
//     static const ModelHandle shared = load_model_from_xml(my_mjcf, "my_env.xml");
//     return shared;  // function-local static: thread-safe initialisation (C++11)
//   }
//   SimData data_{model()};
#pragma once

#include <mujoco/mujoco.h>

#include <cassert>
#include <cstring>
#include <memory>
#include <string>
#include <string_view>
#include <utility>

#include "gcrl/core/error.hpp"

namespace gcrl::env {

// A compiled model, shared read-only. The deleter frees it when the last user goes.
using ModelHandle = std::shared_ptr<const mjModel>;

namespace detail {

struct VfsDeleter {
  void operator()(mjVFS* vfs) const {
    mj_deleteVFS(vfs);  // frees the file buffers MuJoCo allocated
    delete vfs;
  }
};

}  // namespace detail

// Compiles `xml` (the text of an MJCF file) into a model. `filename` is the name the file
// gets inside the virtual file system; MuJoCo's messages quote it. Throws gcrl::Error
// with MuJoCo's own error text if the model does not compile.
inline ModelHandle load_model_from_xml(std::string_view xml, const std::string& filename) {
  if (mj_version() != mjVERSION_HEADER) {
    throw Error("MuJoCo library version " + std::to_string(mj_version()) +
                " does not match the header version " + std::to_string(mjVERSION_HEADER));
  }
  if (filename.empty() || filename.size() >= mjMAXVFSNAME) {
    throw Error("MJCF file name '" + filename + "' is empty or longer than MuJoCo allows");
  }
  // mjVFS holds fixed tables for thousands of files (megabytes): keep it off the stack.
  std::unique_ptr<mjVFS, detail::VfsDeleter> vfs(new mjVFS);
  mj_defaultVFS(vfs.get());
  const int size = static_cast<int>(xml.size());
  if (mj_makeEmptyFileVFS(vfs.get(), filename.c_str(), size) != 0) {
    throw Error("cannot create '" + filename + "' in MuJoCo's virtual file system");
  }
  const int index = mj_findFileVFS(vfs.get(), filename.c_str());
  if (index < 0) throw Error("'" + filename + "' not found in MuJoCo's virtual file system");
  std::memcpy(vfs->filedata[index], xml.data(), xml.size());

  char error[1024] = "";
  mjModel* model = mj_loadXML(filename.c_str(), vfs.get(), error, sizeof(error));
  if (model == nullptr) {
    throw Error("MuJoCo could not load '" + filename + "': " + std::string(error));
  }
  return ModelHandle(model, [](const mjModel* m) { mj_deleteModel(const_cast<mjModel*>(m)); });
}

// One simulation state (mjData) for a shared model. Movable; copying makes a deep copy
// (mj_copyData), so a copied environment continues independently from the same state.
class SimData {
 public:
  explicit SimData(ModelHandle model) : model_(std::move(model)) {
    assert(model_ != nullptr);
    data_ = mj_makeData(model_.get());
    if (data_ == nullptr) throw Error("MuJoCo could not allocate mjData");
  }

  SimData(const SimData& other) : model_(other.model_) {
    if (other.data_ != nullptr) {
      data_ = mj_makeData(model_.get());
      if (data_ == nullptr) throw Error("MuJoCo could not allocate mjData");
      mj_copyData(data_, model_.get(), other.data_);
    }
  }
  SimData(SimData&& other) noexcept
      : model_(std::move(other.model_)), data_(std::exchange(other.data_, nullptr)) {}

  SimData& operator=(const SimData& other) {
    if (this != &other) {
      SimData copy(other);
      swap(copy);
    }
    return *this;
  }
  SimData& operator=(SimData&& other) noexcept {
    if (this != &other) {
      SimData moved(std::move(other));
      swap(moved);
    }
    return *this;
  }

  ~SimData() {
    if (data_ != nullptr) mj_deleteData(data_);
  }

  void swap(SimData& other) noexcept {
    model_.swap(other.model_);
    std::swap(data_, other.data_);
  }

  const mjModel* model() const { return model_.get(); }
  const ModelHandle& model_handle() const { return model_; }
  mjData* get() { return data_; }
  const mjData* get() const { return data_; }
  mjData* operator->() { return data_; }
  const mjData* operator->() const { return data_; }

 private:
  ModelHandle model_;
  mjData* data_ = nullptr;
};

}  // namespace gcrl::env
