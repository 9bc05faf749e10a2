// A CSV file that a training run appends rows to, flushed after each row so a killed run
// leaves every finished row. A resumed run (resume_step >= 0) keeps the rows whose first
// column, the step, is at most the checkpoint's step and drops the later ones: they belonged
// to the interrupted session and will be written again. A file written before columns were
// added at the end keeps its rows, with those columns empty; any other header is an error.
#pragma once

#include <algorithm>
#include <cstdarg>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "gcrl/core/error.hpp"

namespace gcrl::algo {

class CsvFile {
 public:
  CsvFile(const std::filesystem::path& path, const char* header, std::int64_t resume_step = -1) {
    std::vector<std::string> kept;
    if (resume_step >= 0) {
      std::ifstream in(path);
      std::string line;
      std::getline(in, line);
      const std::string padding = added_columns(path, line, header);
      while (std::getline(in, line))
        if (!line.empty() && std::stoll(line.substr(0, line.find(','))) <= resume_step) kept.push_back(line + padding);
    }
    out_ = std::fopen(path.c_str(), "w");
    if (!out_) throw Error("cannot open '" + path.string() + "' for writing");
    std::fprintf(out_, "%s\n", header);
    for (const auto& line : kept) std::fprintf(out_, "%s\n", line.c_str());
    std::fflush(out_);
  }
  CsvFile(const CsvFile&) = delete;
  CsvFile& operator=(const CsvFile&) = delete;
  ~CsvFile() { std::fclose(out_); }

  // One row, printf-style, without the newline.
  [[gnu::format(printf, 2, 3)]] void row(const char* format, ...) {
    va_list arguments;
    va_start(arguments, format);
    std::vfprintf(out_, format, arguments);
    va_end(arguments);
    std::fputc('\n', out_);
    std::fflush(out_);
  }

 private:
  // The empty fields that pad an old row to `header`: one comma per column added at its end.
  static std::string added_columns(const std::filesystem::path& path, const std::string& old_header,
                                   const std::string& header) {
    if (old_header.empty() || old_header == header) return {};
    if (header.starts_with(old_header + ","))
      return std::string(std::count(header.begin() + std::ptrdiff_t(old_header.size()), header.end(), ','), ',');
    throw Error("cannot resume '" + path.string() + "': its columns are '" + old_header + "', expected '" + header +
                "'");
  }

  std::FILE* out_ = nullptr;
};

}  // namespace gcrl::algo
