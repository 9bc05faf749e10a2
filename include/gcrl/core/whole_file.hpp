// Files written whole or not at all: the content goes to a temporary file beside the target,
// which is renamed over it only once complete, so a run killed mid-write leaves the old file
// (or none), never half of a new one. A failed write removes its temporary file.
#pragma once

#include <filesystem>
#include <fstream>
#include <ostream>
#include <string>
#include <string_view>
#include <system_error>

#include "gcrl/core/error.hpp"

namespace gcrl {

// `write_to(temporary)` creates and fills the temporary file however it likes (a stream, a
// C library such as HDF5); it reports failure by throwing.
template <class WriteTo>
void replace_file(const std::filesystem::path& path, WriteTo&& write_to) {
  const std::filesystem::path temporary = path.string() + ".tmp";
  try {
    write_to(temporary);
    std::error_code error;
    std::filesystem::rename(temporary, path, error);
    if (error)
      throw Error("cannot rename '" + temporary.string() + "' to '" + path.string() + "': " + error.message());
  } catch (...) {
    std::error_code ignored;
    std::filesystem::remove(temporary, ignored);
    throw;
  }
}

// The same through a binary std::ostream: `write(out)` writes the content.
template <class Write>
void replace_file_by_stream(const std::filesystem::path& path, Write&& write) {
  replace_file(path, [&](const std::filesystem::path& temporary) {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    if (!out) throw Error("cannot open '" + temporary.string() + "' for writing");
    write(static_cast<std::ostream&>(out));
    out.close();
    if (!out) throw Error("failed writing '" + temporary.string() + "'");
  });
}

inline void replace_file_with_text(const std::filesystem::path& path, std::string_view text) {
  replace_file_by_stream(path, [&](std::ostream& out) { out.write(text.data(), std::streamsize(text.size())); });
}

}  // namespace gcrl
