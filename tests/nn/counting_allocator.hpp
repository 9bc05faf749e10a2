// Counts every operator new of the test_no_allocation binary (counting_allocator.cpp replaces
// the global allocation functions for the whole binary), so a test can assert that a
// steady-state step allocates nothing outside Eigen, whose own allocations
// EIGEN_RUNTIME_NO_MALLOC catches.
#pragma once

#include <atomic>

extern std::atomic<long> allocations;
