// Helpers of the suites that write, damage and read back files (checkpoints, datasets):
// a scratch path, whole-file bytes, and the message of the gcrl::Error a call throws.
#pragma once

#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include "gcrl/core/error.hpp"

namespace gcrl::testing {

// `name` in a scratch folder of the system's temporary directory, created if needed.
inline std::filesystem::path temp_file(const std::string& folder, const std::string& name) {
  auto dir = std::filesystem::temp_directory_path() / folder;
  std::filesystem::create_directories(dir);
  return dir / name;
}

inline std::string read_bytes(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

inline void write_bytes(const std::filesystem::path& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}

// The message of the gcrl::Error that f() throws; empty when it throws none.
std::string error_of(auto&& f) {
  try {
    f();
  } catch (const gcrl::Error& e) {
    return e.what();
  }
  return "";
}

}  // namespace gcrl::testing
