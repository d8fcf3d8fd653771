#include "storage/lod.h"

#include <gtest/gtest.h>

namespace limner::storage {
namespace {

TEST(NodeKey, TheCanonicalSpellingParses) {
  for (const char* key : {"0-0-0-0", "3-7-0-5", "12-4095-17-2", "1-0--1-0", "2147483647-0-0-0"}) {
    const std::optional<LodNode> n = ParseNodeKey(key);
    ASSERT_TRUE(n) << key;
    EXPECT_EQ(n->Key(), key);
  }
  const std::optional<LodNode> n = ParseNodeKey("3-7-0-5");
  EXPECT_EQ(n->depth, 3);
  EXPECT_EQ(n->x, 7);
  EXPECT_EQ(n->y, 0);
  EXPECT_EQ(n->z, 5);
}

TEST(NodeKey, EveryOtherSpellingIsRefused) {
  for (const char* key : {"", "00-0-0-0", "0-00-0-0", "0-0-0-0-7", "0-0-0", "4294967296-0-0-0",
                          "0-2147483648-0-0", "+0-0-0-0", "0-0-0--0", "-1-0-0-0", " 0-0-0-0",
                          "0-0-0-0 ", "0x1-0-0-0", "1-0-0-0.bin", "0--0-0-0"}) {
    EXPECT_FALSE(ParseNodeKey(key)) << "'" << key << "'";
  }
}

}  // namespace
}  // namespace limner::storage
