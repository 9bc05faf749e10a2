// Every gcsl policy on pusher.
#include "gcsl_program.hpp"

int gcsl_program::run_pusher(const CommandLine& options) { return dispatch_policy<gcrl::env::Discretized<gcrl::env::Pusher>>(options); }
