#include "engine/core/lru_cache.h"

#include <gtest/gtest.h>

#include <string>
#include <thread>
#include <vector>

namespace limner {
namespace {

using Cache = LruCache<int, std::string>;

std::shared_ptr<const std::string> Value(const std::string& s) {
  return std::make_shared<const std::string>(s);
}

TEST(LruCache, EvictsLeastRecentlyUsedPastTheByteBound) {
  Cache cache(30);
  cache.Insert(1, Value("one"), 10);
  cache.Insert(2, Value("two"), 10);
  cache.Insert(3, Value("three"), 10);
  ASSERT_TRUE(cache.Find(1));  // 1 is now the most recent; 2 the least
  cache.Insert(4, Value("four"), 10);
  EXPECT_FALSE(cache.Find(2));
  EXPECT_TRUE(cache.Find(1));
  EXPECT_TRUE(cache.Find(3));
  EXPECT_TRUE(cache.Find(4));
  const LruCacheStats s = cache.stats();
  EXPECT_EQ(s.bytes, 30u);
  EXPECT_EQ(s.entries, 3u);
  EXPECT_EQ(s.evictions, 1u);
  EXPECT_EQ(s.hits, 4u);
  EXPECT_EQ(s.misses, 1u);
}

TEST(LruCache, ValueLargerThanTheCacheIsHandedOutNotKept) {
  Cache cache(10);
  cache.Insert(1, Value("small"), 5);
  auto big = cache.Insert(2, Value("huge"), 11);
  ASSERT_TRUE(big);
  EXPECT_EQ(*big, "huge");
  EXPECT_FALSE(cache.Find(2));
  EXPECT_TRUE(cache.Find(1));  // nothing was evicted for it
}

TEST(LruCache, InsertKeepsTheFirstCopyPutReplaces) {
  Cache cache(100);
  cache.Insert(1, Value("first"), 10);
  EXPECT_EQ(*cache.Insert(1, Value("second"), 10), "first");
  EXPECT_EQ(*cache.Put(1, Value("third"), 20), "third");
  EXPECT_EQ(*cache.Find(1), "third");
  EXPECT_EQ(cache.stats().bytes, 20u);
  cache.Erase(1);
  EXPECT_EQ(cache.stats().bytes, 0u);
  EXPECT_FALSE(cache.Find(1));
}

TEST(LruCache, AnEvictedValueStaysAliveForItsHolder) {
  Cache cache(10);
  auto held = cache.Insert(1, Value("held"), 10);
  cache.Insert(2, Value("next"), 10);
  EXPECT_FALSE(cache.Find(1));
  EXPECT_EQ(*held, "held");
}

TEST(LruCache, GetOrLoadLoadsOnceWhenWarmAndStaysBoundedUnderThreads) {
  Cache cache(1000);
  int loads = 0;
  auto load = [&](size_t* bytes) {
    ++loads;
    *bytes = 10;
    return Value("v");
  };
  cache.GetOrLoad(7, load);
  cache.GetOrLoad(7, load);
  EXPECT_EQ(loads, 1);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&cache, t] {
      for (int i = 0; i < 2000; ++i)
        cache.GetOrLoad((i * 7 + t) % 300, [](size_t* bytes) {
          *bytes = 10;
          return Value("x");
        });
    });
  for (auto& th : threads) th.join();
  EXPECT_LE(cache.stats().bytes, 1000u);
  EXPECT_EQ(cache.stats().entries, cache.stats().bytes / 10);
}

}  // namespace
}  // namespace limner
