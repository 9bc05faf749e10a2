// Linked into every benchmark: the heap keeps freed blocks, as in the gcrl programs and as in
// PyTorch's reference configuration (torch_bench.py's glibc-notrim), before any benchmark runs.
#include "gcrl/core/retained_heap.hpp"

namespace {
[[maybe_unused]] const bool heap_retained = gcrl::retain_freed_memory();
}  // namespace
