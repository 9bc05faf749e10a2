// retain_freed_memory(): after it, a large block comes from the heap rather than a fresh
// mapping, and freeing it leaves the heap as large as it was. Its own binary, so that this
// process has not yet raised glibc's mmap threshold by freeing large blocks elsewhere.
#include <doctest/doctest.h>

#include <cstdlib>
#include <cstring>

#include "gcrl/core/retained_heap.hpp"

#if defined(__GLIBC__)

namespace {

constexpr std::size_t eight_mib = std::size_t(8) << 20;

// The pointer escapes through a volatile, so the compiler cannot drop the malloc/free pair.
void* volatile kept = nullptr;

void* touched_block(std::size_t bytes) {
  kept = std::malloc(bytes);
  REQUIRE(kept != nullptr);
  std::memset(kept, 1, bytes);
  return kept;
}

}  // namespace

TEST_CASE("retain_freed_memory: large blocks come from the heap and stay there") {
  // glibc's default: a fresh 8 MiB block is its own mapping.
  const auto fresh = mallinfo2();
  void* block = touched_block(eight_mib);
  CHECK(mallinfo2().hblks == fresh.hblks + 1);
  std::free(block);

  REQUIRE(gcrl::retain_freed_memory());
  const auto before = mallinfo2();
  block = touched_block(2 * eight_mib);  // larger than anything freed so far
  const auto during = mallinfo2();
  CHECK(during.hblks == before.hblks);  // no new mapping
  CHECK(during.arena >= before.arena + 2 * eight_mib);
  std::free(block);
  CHECK(mallinfo2().arena == during.arena);  // nothing handed back to the kernel
}

#else

TEST_CASE("retain_freed_memory: reports that it does nothing outside glibc") { CHECK_FALSE(gcrl::retain_freed_memory()); }

#endif
