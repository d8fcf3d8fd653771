#include "storage/process_memory.h"

#include <malloc.h>

#include <cstdlib>

namespace limner::storage {

void ConfigureAllocatorForLargeMaps() {
  // glibc's own variables win: MALLOC_MMAP_THRESHOLD_ set by hand is kept.
  if (std::getenv("MALLOC_MMAP_THRESHOLD_") != nullptr) return;
  ::mallopt(M_MMAP_THRESHOLD, kLargeAllocationBytes);
  // Free heap above this at the top is returned at once (the default 128 kB
  // becomes dynamic too once the threshold is set by hand).
  ::mallopt(M_TRIM_THRESHOLD, 2 * kLargeAllocationBytes);
}

void ReleaseFreedMemory() { ::malloc_trim(0); }

}  // namespace limner::storage
