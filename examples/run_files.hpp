// What the example programs write into a run's folder: a text file replaced whole (written
// beside it, then renamed over it, so a run killed mid-write leaves the old file or the new
// one, never half of one), and the peak memory the summaries report.
#pragma once

#include <sys/resource.h>

#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>
#include <system_error>

#include "gcrl/core/error.hpp"

namespace examples {

inline void write_file_atomically(const std::filesystem::path& path, std::string_view text) {
  const auto temporary = std::filesystem::path(path.string() + ".tmp");
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    out.write(text.data(), std::streamsize(text.size()));
    out.close();
    if (!out) throw gcrl::Error("cannot write " + temporary.string());
  }
  std::error_code error;
  std::filesystem::rename(temporary, path, error);
  if (error) throw gcrl::Error("cannot rename " + temporary.string() + " to " + path.string() + ": " + error.message());
}

// The process's peak resident memory so far, in MiB (Linux reports ru_maxrss in KiB).
inline double peak_rss_mb() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return double(usage.ru_maxrss) / 1024.0;
}

}  // namespace examples
