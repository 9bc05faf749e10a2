// Every gcsl policy on lunar.
#include "gcsl_program.hpp"

int gcsl_program::run_lunar(const CommandLine& options) { return dispatch_policy<gcrl::env::LunarGoal>(options); }
