// retain_freed_memory(): keeps memory a program frees in its heap, for the next allocation,
// instead of handing it back to the kernel.
//
// Why: a training step whose shapes change from step to step resizes its workspaces every
// step (full decoding's hindsight masks change how many tokens are decoded; length groups
// change how long each group runs), and Eigen reallocates on every change of size. glibc
// serves such buffers (above 128 KiB, and above a threshold that it raises only as large
// blocks are freed) by mmap, and gives freed pages at the top of the heap back to the kernel,
// so each step faults its workspaces in again and the kernel zeroes them. Measured
// (docs/results.md, issue 5): full-s+tgt+vr on lunar trains 1.4× faster with it, the S-size
// grouped benchmark step 4% faster. PyTorch's reference configuration (torch_bench.py's
// glibc-notrim) sets the same two thresholds through GLIBC_TUNABLES.
//
// Process-wide, so the library never calls it by itself: the gcrl programs call it first
// thing in main, and so should a program that trains. The cost is that the process keeps its
// peak heap. A buffer above 32 MiB (glibc's largest mmap threshold on 64-bit) is still mapped
// and unmapped.
#pragma once

#include <climits>  // first: through <features.h> it defines __GLIBC__ where glibc is the C library

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace gcrl {

// Returns whether the setting took (false where the C library is not glibc).
inline bool retain_freed_memory() {
#if defined(__GLIBC__)
  constexpr int largest_mmap_threshold = 32 * 1024 * 1024;
  return mallopt(M_MMAP_THRESHOLD, largest_mmap_threshold) == 1 && mallopt(M_TRIM_THRESHOLD, INT_MAX) == 1;
#else
  return false;
#endif
}

}  // namespace gcrl
