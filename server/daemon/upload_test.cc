#include "server/daemon/upload.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "tests/support/http_fixture.h"
#include "tests/support/temp_dir.h"

namespace limner::daemon {
namespace {

using limner::testing::HttpFixture;
using limner::testing::TempDir;

constexpr uint64_t kLimit = 1000;

void AddUpload(HttpFixture& http, const std::string& path) {
  http.router().Add("PUT", "/upload",
                    [path](const httplib::Request& req, httplib::Response& res,
                           const httplib::ContentReader* reader) {
                      const uint64_t n = ReceiveToFile(req, *reader, path, kLimit);
                      SendJson(res, 200, nlohmann::json{{"bytes", n}}.dump());
                    });
  http.router().Add("POST", "/text",
                    [](const httplib::Request& req, httplib::Response& res,
                       const httplib::ContentReader* reader) {
                      const std::string body = ReceiveToString(req, *reader, kLimit);
                      SendJson(res, 200, nlohmann::json{{"bytes", body.size()}}.dump());
                    });
}

TEST(Upload, BodyWithinTheLimitIsStoredWhole) {
  TempDir dir;
  const std::string path = dir.path() + "/body";
  HttpFixture http;
  AddUpload(http, path);
  http.Start();
  httplib::Client c = http.Client();
  const std::string body(kLimit, 'x');
  auto r = c.Put("/upload", body, "application/octet-stream");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(nlohmann::json::parse(r->body)["bytes"], kLimit);
  EXPECT_EQ(std::filesystem::file_size(path), kLimit);
}

TEST(Upload, OverTheLimitIs413AndLeavesNoFile) {
  TempDir dir;
  const std::string path = dir.path() + "/body";
  HttpFixture http;
  AddUpload(http, path);
  http.Start();
  httplib::Client c = http.Client();
  auto r = c.Put("/upload", std::string(kLimit + 1, 'x'), "application/octet-stream");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 413);
  EXPECT_NE(r->body.find("payload_too_large"), std::string::npos);
  EXPECT_FALSE(std::filesystem::exists(path));
  // The connection stays in sync: the next request on it is answered.
  r = c.Post("/text", std::string(10, 'y'), "text/plain");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(nlohmann::json::parse(r->body)["bytes"], 10);
}

TEST(Upload, ChunkedBodiesAreCountedToo) {
  TempDir dir;
  HttpFixture http;
  AddUpload(http, dir.path() + "/body");
  http.Start();
  httplib::Client c = http.Client();
  // A content provider without a length makes httplib send chunked encoding:
  // no Content-Length for the limit to check up front.
  size_t sent = 0;
  auto r = c.Put(
      "/upload",
      [&sent](size_t, httplib::DataSink& sink) {
        if (sent >= 3 * kLimit) {
          sink.done();
          return true;
        }
        const std::string chunk(500, 'z');
        sent += chunk.size();
        return sink.write(chunk.data(), chunk.size());
      },
      "application/octet-stream");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 413);
}

}  // namespace
}  // namespace limner::daemon
