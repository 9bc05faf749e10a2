// gcsl: train a goal-conditioned policy with GCSL on a built-in environment.
//
//   gcsl --env pointmass-empty --policy mlp --steps 200000 --seed 0 --out runs/empty-0
//   gcsl --resume runs/empty-0            (continues an interrupted run)
//   gcsl --evaluate runs/empty-0          (evaluates its latest checkpoint on fresh episodes)
//
// Writes OUT/curve.csv, OUT/checkpoint.safetensors (the whole run), OUT/policy.safetensors
// (the final weights, PyTorch state_dict names) and OUT/summary.json. The run's settings are
// kept in OUT/arguments.txt so that --resume needs nothing else.
#include <cstdio>
#include <string>

#include "gcrl/core/retained_heap.hpp"
#include "gcsl_program.hpp"

namespace {

using gcsl_program::fail;
using gcsl_program::CommandLine;

int dispatch_env(const CommandLine& options) {
  gcsl_program::parse_policy(options.values.at("policy"));  // a bad name fails before any work
  const std::string& env = options.values.at("env");
  if (env == "pointmass-empty") return gcsl_program::run_pointmass_empty(options);
  if (env == "pointmass-rooms") return gcsl_program::run_pointmass_rooms(options);
  if (env == "lunar") return gcsl_program::run_lunar(options);
  if (env == "pusher") return gcsl_program::run_pusher(options);
  if (env == "door") return gcsl_program::run_door(options);
  fail("unknown environment '" + env + "'");
}

}  // namespace

int main(int argc, char** argv) {
  gcrl::retain_freed_memory();  // training steps resize their workspaces (core/retained_heap.hpp)
  auto options = gcsl_program::command_line();
  options.parse_command_line(argc, argv);
  if (options.values.at("out").empty())
    options.values["out"] = "runs/" + options.values.at("env") + "-" + options.values.at("policy") + "-" +
                            options.values.at("seed");
  try {
    return dispatch_env(options);
  } catch (const gcrl::Error& error) {
    std::fprintf(stderr, "\n%s\n", error.what());
    return 1;
  }
}
