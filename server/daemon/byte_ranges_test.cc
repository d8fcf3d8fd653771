#include "server/daemon/byte_ranges.h"

#include <gtest/gtest.h>

#include "tests/support/http_fixture.h"

namespace limner::daemon {
namespace {

using limner::testing::HttpFixture;

// A 100-byte body "0123456789" x 10 served through SendRanged.
void AddBody(HttpFixture& http, size_t size) {
  http.router().Add(
      "GET", "/body",
      [size](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        auto bytes = std::make_shared<std::string>();
        for (size_t i = 0; i < size; ++i) bytes->push_back(static_cast<char>('0' + i % 10));
        SendRanged(req, res, bytes->size(), "application/octet-stream",
                   [bytes](size_t offset, size_t length, httplib::DataSink& sink) {
                     return sink.write(bytes->data() + offset, length);
                   });
      });
}

httplib::Result GetRange(httplib::Client& c, const std::string& range) {
  return c.Get("/body", {{"Range", range}});
}

TEST(ByteRanges, OneRangeIs206WithContentRange) {
  HttpFixture http;
  AddBody(http, 100);
  http.Start();
  httplib::Client c = http.Client();
  auto r = GetRange(c, "bytes=10-14");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 206);
  EXPECT_EQ(r->body, "01234");
  EXPECT_EQ(r->get_header_value("Content-Range"), "bytes 10-14/100");
  r = GetRange(c, "bytes=95-");
  EXPECT_EQ(r->status, 206);
  EXPECT_EQ(r->body, "56789");
  r = GetRange(c, "bytes=-3");  // suffix
  EXPECT_EQ(r->status, 206);
  EXPECT_EQ(r->body, "789");
  EXPECT_EQ(r->get_header_value("Content-Range"), "bytes 97-99/100");
}

TEST(ByteRanges, WholeBodyWithoutRangeOrWithSeveral) {
  HttpFixture http;
  AddBody(http, 100);
  http.Start();
  httplib::Client c = http.Client();
  auto r = c.Get("/body");
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->body.size(), 100u);
  EXPECT_EQ(r->get_header_value("Accept-Ranges"), "bytes");
  r = GetRange(c, "bytes=0-1,5-6");
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(r->body.size(), 100u);
}

TEST(ByteRanges, PastTheEndIs416WithTheSize) {
  HttpFixture http;
  AddBody(http, 100);
  http.Start();
  httplib::Client c = http.Client();
  auto r = GetRange(c, "bytes=100-");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 416);
  EXPECT_EQ(r->get_header_value("Content-Range"), "bytes */100");
  EXPECT_NE(r->body.find("range_not_satisfiable"), std::string::npos);
  EXPECT_EQ(r->get_header_value("Content-Type"), "application/json");
}

}  // namespace
}  // namespace limner::daemon
