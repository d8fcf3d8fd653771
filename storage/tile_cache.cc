#include "storage/tile_cache.h"

namespace limner::storage {

TileCache::TileCache(const TileStore& store, size_t capacity_bytes)
    : store_(store), capacity_(capacity_bytes) {}

std::shared_ptr<const TileData> TileCache::Get(uint32_t id) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = entries_.find(id);
    if (it != entries_.end()) {
      ++hits_;
      lru_.splice(lru_.begin(), lru_, it->second.lru);
      return it->second.tile;
    }
    ++misses_;
  }
  // Read outside the lock so one slow disk read does not stall every hit.
  auto tile = std::make_shared<const TileData>(store_.ReadTile(id));
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = entries_.find(id);
  if (it != entries_.end()) return it->second.tile;
  const size_t b = tile->bytes();
  if (b > capacity_) return tile;  // larger than the whole cache: hand out, keep nothing
  lru_.push_front(id);
  entries_.emplace(id, Entry{tile, lru_.begin()});
  bytes_ += b;
  EvictLocked();
  return tile;
}

void TileCache::EvictLocked() {
  while (bytes_ > capacity_ && !lru_.empty()) {
    const uint32_t victim = lru_.back();
    lru_.pop_back();
    auto it = entries_.find(victim);
    bytes_ -= it->second.tile->bytes();
    entries_.erase(it);
    ++evictions_;
  }
}

TileCacheStats TileCache::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  TileCacheStats s;
  s.hits = hits_;
  s.misses = misses_;
  s.evictions = evictions_;
  s.bytes = bytes_;
  s.entries = entries_.size();
  s.capacity_bytes = capacity_;
  return s;
}

void TileCache::Clear() {
  std::lock_guard<std::mutex> lock(mutex_);
  entries_.clear();
  lru_.clear();
  bytes_ = 0;
}

}  // namespace limner::storage
