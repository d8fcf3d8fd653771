// A store's decoded tiles in the byte-bounded LRU (--cache-mb).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>

#include "engine/core/lru_cache.h"
#include "storage/tile_store.h"

namespace limner::storage {

using TileCacheStats = LruCacheStats;

// Decoded tiles of one store, loaded on a miss. Concurrent misses of the
// same tile may both read it; one copy is kept.
class TileCache {
 public:
  TileCache(const TileStore& store, size_t capacity_bytes)
      : store_(store), tiles_(capacity_bytes) {}
  static size_t MegabytesToBytes(size_t mb) { return mb << 20; }

  std::shared_ptr<const TileData> Get(uint32_t tile_id) {
    return tiles_.GetOrLoad(tile_id, [&](size_t* bytes) {
      auto tile = std::make_shared<const TileData>(store_.ReadTile(tile_id));
      *bytes = tile->bytes();
      return tile;
    });
  }
  TileCacheStats stats() const { return tiles_.stats(); }
  void Clear() { tiles_.Clear(); }

 private:
  const TileStore& store_;
  LruCache<uint32_t, TileData> tiles_;
};

}  // namespace limner::storage
