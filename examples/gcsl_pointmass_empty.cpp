// Every gcsl policy on pointmass-empty.
#include "gcsl_program.hpp"

int gcsl_program::run_pointmass_empty(const CommandLine& options) { return dispatch_policy<gcrl::env::Discretized<gcrl::env::PointMass<gcrl::env::Layout::Empty>>>(options); }
