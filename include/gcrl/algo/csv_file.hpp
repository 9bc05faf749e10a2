// A CSV file that a training run appends rows to, flushed after each row so a killed run
// leaves every finished row. A resumed run (resume_step >= 0) keeps the rows whose first
// column, the step, is at most the checkpoint's step and drops the later ones: they belonged
// to the interrupted session and will be written again.
#pragma once

#include <cstdarg>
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
      std::getline(in, line);  // header
      while (std::getline(in, line))
        if (!line.empty() && std::stoll(line.substr(0, line.find(','))) <= resume_step) kept.push_back(line);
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
  std::FILE* out_ = nullptr;
};

}  // namespace gcrl::algo
