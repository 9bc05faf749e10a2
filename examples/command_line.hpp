// The example programs' command line: --NAME VALUE for every NAME with a default, --quiet,
// --help and, for programs whose runs can be resumed, --resume DIR. A resumed run gets its
// saved settings back (DIR/arguments.txt) and only the flags in `may_change_on_resume` may
// differ from them, so a resume can never silently train a different run. A program may also
// take --evaluate DIR (evaluate_saved_runs): the saved settings again, with its own set of
// flags that may change.
#pragma once

#include <cstdio>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "gcrl/core/whole_file.hpp"
#include "peak_memory.hpp"

namespace examples {

struct CommandLine {
  // A program without --resume.
  CommandLine(const char* program_name, const char* usage_text, std::map<std::string, std::string> defaults)
      : program(program_name), usage(usage_text), values(std::move(defaults)) {}
  // A program with --resume DIR, on which only the flags in may_change_on_resume may change.
  CommandLine(const char* program_name, const char* usage_text, std::map<std::string, std::string> defaults,
              std::set<std::string> may_change_on_resume)
      : program(program_name), usage(usage_text), values(std::move(defaults)), takes_resume(true),
        resumable(std::move(may_change_on_resume)) {}

  const char* program;
  const char* usage;
  std::map<std::string, std::string> values;
  bool takes_resume = false;
  std::set<std::string> resumable;
  bool quiet = false;
  std::string resume;
  bool takes_evaluate = false;
  std::set<std::string> evaluable;
  std::string evaluate;

  // Also accept --evaluate DIR, on which only the flags in may_change_on_evaluate may change.
  void evaluate_saved_runs(std::set<std::string> may_change_on_evaluate) {
    takes_evaluate = true;
    evaluable = std::move(may_change_on_evaluate);
  }

  [[noreturn]] void fail(const std::string& message) const {
    std::fprintf(stderr, "%s: %s\n\n%s", program, message.c_str(), usage);
    std::exit(2);
  }

  const std::string& text(const std::string& name) const { return values.at(name); }

  std::int64_t integer(const std::string& name, std::int64_t min) const {
    const std::string& value_text = values.at(name);
    std::size_t used = 0;
    long long value = 0;
    try {
      value = std::stoll(value_text, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != value_text.size() || value_text.empty() || value < min)
      fail("--" + name + " needs an integer >= " + std::to_string(min) + ", got '" + value_text + "'");
    return value;
  }

  // A number in [low, high]; NaN and text with anything after the number are refused.
  double number(const std::string& name, double low, double high) const {
    const std::string& value_text = values.at(name);
    std::size_t used = 0;
    double value = 0;
    try {
      value = std::stod(value_text, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != value_text.size() || value_text.empty() || !(value >= low && value <= high))
    {
      char range[64];
      std::snprintf(range, sizeof range, "[%g, %g]", low, high);
      fail("--" + name + " needs a number in " + range + ", got '" + value_text + "'");
    }
    return value;
  }

  // Returns the names set on this command line.
  std::set<std::string> parse(const std::vector<std::string>& arguments) {
    std::set<std::string> given;
    for (std::size_t i = 0; i < arguments.size(); ++i) {
      const std::string& flag = arguments[i];
      if (flag == "--help" || flag == "-h") {
        std::fputs(usage, stdout);
        std::exit(0);
      }
      if (flag == "--quiet") {
        quiet = true;
        continue;
      }
      if (flag.rfind("--", 0) != 0) fail("unexpected argument '" + flag + "'");
      const std::string name = flag.substr(2);
      const bool is_resume = takes_resume && name == "resume";
      const bool is_evaluate = takes_evaluate && name == "evaluate";
      if (!is_resume && !is_evaluate && !values.count(name)) fail("unknown option '" + flag + "'");
      if (i + 1 >= arguments.size()) fail("option '" + flag + "' needs a value");
      if (is_resume)
        resume = arguments[++i];
      else if (is_evaluate)
        evaluate = arguments[++i];
      else
        values[name] = arguments[++i];
      given.insert(name);
    }
    return given;
  }

  // Parses the command line; with --resume DIR or --evaluate DIR, loads DIR/arguments.txt
  // under it.
  void parse_command_line(int argc, char** argv) {
    const std::vector<std::string> arguments(argv + 1, argv + argc);
    const auto given = parse(arguments);
    if (!resume.empty() && !evaluate.empty()) fail("--resume and --evaluate cannot go together");
    if (!resume.empty()) load_saved_settings("resume", resume, resumable, given);
    if (!evaluate.empty()) load_saved_settings("evaluate", evaluate, evaluable, given);
  }

  // The settings saved in folder/arguments.txt under the command line's; a given flag outside
  // may_change must agree with them.
  void load_saved_settings(const std::string& folder_flag, const std::string& folder,
                           const std::set<std::string>& may_change, const std::set<std::string>& given) {
    const auto path = std::filesystem::path(folder) / "arguments.txt";
    std::ifstream in(path);
    if (!in)
      fail("cannot " + folder_flag + ": '" + path.string() + "' not found (not a " + program + " output folder?)");
    const auto command_line = values;
    for (std::string line; std::getline(in, line);) {  // NAME VALUE, the value to the line's end
      const auto space = line.find(' ');
      const std::string name = line.substr(0, space);
      if (space != std::string::npos && values.count(name)) values[name] = line.substr(space + 1);
    }
    for (const auto& flag : given) {
      if (flag == folder_flag) continue;
      if (!may_change.count(flag) && command_line.at(flag) != values.at(flag))
        fail("--" + flag + " cannot change on --" + folder_flag + " (the run was started with '" + values.at(flag) +
             "')");
      values[flag] = command_line.at(flag);
    }
    values["out"] = folder;
  }

  void save(const std::filesystem::path& path) const {
    std::string text;
    for (const auto& [name, value] : values) text += name + ' ' + value + '\n';
    gcrl::replace_file_with_text(path, text);
  }
};

}  // namespace examples
