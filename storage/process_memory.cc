#include "storage/process_memory.h"

#include <malloc.h>

namespace limner::storage {

void ConfigureAllocatorForLargeMaps() {
  constexpr int kMmapThreshold = 4 << 20;
  ::mallopt(M_MMAP_THRESHOLD, kMmapThreshold);
  // Free heap above this at the top is returned at once (the default 128 kB
  // becomes dynamic too once the threshold is set by hand).
  ::mallopt(M_TRIM_THRESHOLD, 2 * kMmapThreshold);
}

void ReleaseFreedMemory() { ::malloc_trim(0); }

}  // namespace limner::storage
