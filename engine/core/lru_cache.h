// The one cache of the code base: thread-safe, least recently used out
// first, bounded in bytes. Tiles, encoded viewer nodes and payloads, decoded
// images and open stores all live in one of these. Values are shared: one
// evicted while a user holds it stays alive for that user, so the bound
// counts what the cache itself retains.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <utility>

namespace limner {

struct LruCacheStats {
  uint64_t hits = 0, misses = 0, evictions = 0;
  size_t bytes = 0;  // retained now
  size_t entries = 0;
  size_t capacity_bytes = 0;
};

template <typename Key, typename Value, typename Hash = std::hash<Key>>
class LruCache {
 public:
  using Ptr = std::shared_ptr<const Value>;

  explicit LruCache(size_t capacity_bytes) : capacity_(capacity_bytes) {}

  // The entry for `key` (made most recent), or null; counts a hit or a miss.
  Ptr Find(const Key& key) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = entries_.find(key);
    if (it == entries_.end()) {
      ++misses_;
      return nullptr;
    }
    ++hits_;
    lru_.splice(lru_.begin(), lru_, it->second.lru);
    return it->second.value;
  }

  // Keeps `value` (costing `bytes`) under `key` unless an entry is there
  // already, which is returned instead (two loads of one key keep one
  // copy). A value larger than the whole cache is returned, not kept.
  Ptr Insert(const Key& key, Ptr value, size_t bytes) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = entries_.find(key);
    if (it != entries_.end()) return it->second.value;
    if (bytes > capacity_) return value;
    lru_.push_front(key);
    entries_.emplace(key, Entry{value, bytes, lru_.begin()});
    bytes_ += bytes;
    EvictLocked();
    return value;
  }

  // Replaces whatever `key` held.
  Ptr Put(const Key& key, Ptr value, size_t bytes) {
    Erase(key);
    return Insert(key, std::move(value), bytes);
  }

  // Find, else load(&bytes) outside the lock (a slow load stalls no hit),
  // then Insert.
  template <typename Load>
  Ptr GetOrLoad(const Key& key, const Load& load) {
    if (Ptr hit = Find(key)) return hit;
    size_t bytes = 0;
    Ptr value = load(&bytes);
    return Insert(key, std::move(value), bytes);
  }

  void Erase(const Key& key) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = entries_.find(key);
    if (it == entries_.end()) return;
    bytes_ -= it->second.bytes;
    lru_.erase(it->second.lru);
    entries_.erase(it);
  }

  void Clear() {
    std::lock_guard<std::mutex> lock(mutex_);
    entries_.clear();
    lru_.clear();
    bytes_ = 0;
  }

  LruCacheStats stats() const {
    std::lock_guard<std::mutex> lock(mutex_);
    LruCacheStats s;
    s.hits = hits_;
    s.misses = misses_;
    s.evictions = evictions_;
    s.bytes = bytes_;
    s.entries = entries_.size();
    s.capacity_bytes = capacity_;
    return s;
  }

  // Every entry, most recent first (for totals over what is open).
  void ForEach(const std::function<void(const Key&, const Ptr&)>& visit) const {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const Key& k : lru_) visit(k, entries_.at(k).value);
  }

 private:
  struct Entry {
    Ptr value;
    size_t bytes;
    typename std::list<Key>::iterator lru;
  };

  void EvictLocked() {
    while (bytes_ > capacity_ && !lru_.empty()) {
      auto it = entries_.find(lru_.back());
      bytes_ -= it->second.bytes;
      entries_.erase(it);
      lru_.pop_back();
      ++evictions_;
    }
  }

  const size_t capacity_;
  mutable std::mutex mutex_;
  std::list<Key> lru_;  // front = most recent
  std::unordered_map<Key, Entry, Hash> entries_;
  size_t bytes_ = 0;
  uint64_t hits_ = 0, misses_ = 0, evictions_ = 0;
};

}  // namespace limner
