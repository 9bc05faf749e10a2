// Every gcsl policy on door.
#include "gcsl_program.hpp"

int gcsl_program::run_door(const CommandLine& options) { return dispatch_policy<gcrl::env::Discretized<gcrl::env::Door>>(options); }
