// A thread-safe LRU cache of decoded tiles bounded in bytes (--cache-mb).
// Entries are shared_ptr<const TileData>: a tile evicted while a reader still
// holds it stays alive for that reader, so the bound counts what the cache
// itself retains.
#pragma once

#include <cstddef>
#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>

#include "storage/tile_store.h"

namespace limner::storage {

struct TileCacheStats {
  uint64_t hits = 0;
  uint64_t misses = 0;
  uint64_t evictions = 0;
  size_t bytes = 0;  // currently retained
  size_t entries = 0;
  size_t capacity_bytes = 0;
};

class TileCache {
 public:
  TileCache(const TileStore& store, size_t capacity_bytes);
  static size_t MegabytesToBytes(size_t mb) { return mb << 20; }

  // Loads on a miss. Concurrent misses of the same tile may both read it;
  // one copy is kept.
  std::shared_ptr<const TileData> Get(uint32_t tile_id);
  TileCacheStats stats() const;
  void Clear();

 private:
  struct Entry {
    std::shared_ptr<const TileData> tile;
    std::list<uint32_t>::iterator lru;
  };
  void EvictLocked();

  const TileStore& store_;
  const size_t capacity_;
  mutable std::mutex mutex_;
  std::list<uint32_t> lru_;  // front = most recent
  std::unordered_map<uint32_t, Entry> entries_;
  size_t bytes_ = 0;
  uint64_t hits_ = 0, misses_ = 0, evictions_ = 0;
};

}  // namespace limner::storage
