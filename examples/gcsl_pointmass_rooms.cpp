// Every gcsl policy on pointmass-rooms.
#include "gcsl_program.hpp"

int gcsl_program::run_pointmass_rooms(const CommandLine& options) { return dispatch_policy<gcrl::env::Discretized<gcrl::env::PointMass<gcrl::env::Layout::Rooms>>>(options); }
