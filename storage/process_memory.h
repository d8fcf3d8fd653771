// How the process's heap gives memory back. A 100 M-point session frees
// buffers of every size between stages (ingest blocks, halo gathers, a
// scene's arrays, candidate runs); left to glibc's defaults they stay
// resident and one stage's peak sits under the next.
#pragma once

namespace limner::storage {

// Allocations of this size and more get their own mappings.
constexpr int kLargeAllocationBytes = 4 << 20;

// Call once at start, before threads: allocations of kLargeAllocationBytes
// and more get their own mappings, returned to the system when freed.
// glibc's default threshold rises with every large free (up to 32 MB), so
// the big arrays of a huge scene would otherwise land on the heap and
// fragment it. MALLOC_MMAP_THRESHOLD_ in the environment overrides this.
void ConfigureAllocatorForLargeMaps();

// Returns freed heap pages to the system (all arenas). Cheap: a page walk.
void ReleaseFreedMemory();

}  // namespace limner::storage
