#include "server/daemon/router.h"

#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "server/daemon/api_error.h"
#include "storage/errors.h"
#include "tests/support/http_fixture.h"

namespace limner::daemon {
namespace {

using limner::testing::HttpFixture;

void Echo(const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
  std::string matches;
  for (size_t i = 1; i < req.matches.size(); ++i)
    matches += "[" + std::string(req.matches[i]) + "]";
  SendJson(res, 200, nlohmann::json{{"matches", matches}}.dump());
}

std::string ErrorCode(const httplib::Result& r) {
  return nlohmann::json::parse(r->body).at("error").at("code").get<std::string>();
}

TEST(Router, PathTemplatesMatchOneSegmentOrTheRest) {
  HttpFixture http;
  http.router().Add("GET", "/api/v1/sessions/{sid}", Echo);
  http.router().Add("GET", "/api/v1/sessions/{sid}/images/{filename}", Echo);
  http.Start();
  httplib::Client c = http.Client();
  auto r = c.Get("/api/v1/sessions/abc");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(nlohmann::json::parse(r->body)["matches"], "[abc]");
  // {sid} is one segment: a deeper path is not that route.
  r = c.Get("/api/v1/sessions/abc/def");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 404);
  EXPECT_EQ(r->get_header_value("Content-Type"), "application/json");
  // {filename} takes the rest, slashes included, so the handler can name it.
  r = c.Get("/api/v1/sessions/s1/images/a/b.jpg");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  EXPECT_EQ(nlohmann::json::parse(r->body)["matches"], "[s1][a/b.jpg]");
  EXPECT_EQ(http.router().routes().size(), 2u);
  EXPECT_EQ(http.router().routes()[1].path, "/api/v1/sessions/{sid}/images/{filename}");
}

TEST(Router, OtherMethodOnAServedPathIs405WithAllow) {
  HttpFixture http;
  http.router().Add("GET", "/api/v1/sessions/{sid}", Echo);
  http.router().Add("DELETE", "/api/v1/sessions/{sid}", Echo);
  http.Start();
  httplib::Client c = http.Client();
  auto r = c.Post("/api/v1/sessions/abc", "{}", "application/json");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 405);
  EXPECT_EQ(r->get_header_value("Allow"), "GET, HEAD, DELETE, OPTIONS");
  EXPECT_EQ(http.router().AllowedMethods("/api/v1/sessions/x"), "GET, DELETE, OPTIONS");
  EXPECT_EQ(http.router().AllowedMethods("/nowhere"), "");
  r = c.Post("/nowhere", "{}", "application/json");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 404);
}

TEST(Router, ExceptionsBecomeJsonErrorsWithTheirStatus) {
  HttpFixture http;
  http.router().Add("GET", "/bad",
                    [](const httplib::Request&, httplib::Response&, const httplib::ContentReader*) {
                      throw Error("the input is wrong");
                    });
  http.router().Add("GET", "/missing",
                    [](const httplib::Request&, httplib::Response&, const httplib::ContentReader*) {
                      throw storage::NotFound("session 'x' not found");
                    });
  http.router().Add("GET", "/busy",
                    [](const httplib::Request&, httplib::Response&, const httplib::ContentReader*) {
                      throw storage::Conflict("session 'x' is processing");
                    });
  http.router().Add("GET", "/ours",
                    [](const httplib::Request&, httplib::Response&, const httplib::ContentReader*) {
                      throw storage::InternalError("/secret/path/catalog.sqlite: disk I/O error");
                    });
  http.router().Add("GET", "/api",
                    [](const httplib::Request&, httplib::Response&, const httplib::ContentReader*) {
                      throw ApiError(413, "too_large", "body too large");
                    });
  http.Start();
  httplib::Client c = http.Client();
  auto r = c.Get("/bad");
  EXPECT_EQ(r->status, 400);
  EXPECT_NE(r->body.find("the input is wrong"), std::string::npos);
  r = c.Get("/missing");
  EXPECT_EQ(r->status, 404);
  EXPECT_EQ(ErrorCode(r), "not_found");
  r = c.Get("/busy");
  EXPECT_EQ(r->status, 409);
  r = c.Get("/ours");
  EXPECT_EQ(r->status, 500);
  // Our own failures never reach the client with their paths.
  EXPECT_EQ(r->body.find("/secret"), std::string::npos) << r->body;
  r = c.Get("/api");
  EXPECT_EQ(r->status, 413);
  EXPECT_EQ(ErrorCode(r), "too_large");
}

TEST(Router, TokenGuardsStateChangingRoutesOnly) {
  HttpFixture http("s3cret");
  http.router().Add("GET", "/thing", Echo);
  http.router().Add("POST", "/thing", Echo);
  http.Start();
  httplib::Client c = http.Client();
  EXPECT_EQ(c.Get("/thing")->status, 200);
  auto r = c.Post("/thing", "{}", "application/json");
  EXPECT_EQ(r->status, 401);
  EXPECT_EQ(c.Post("/thing", {{"Authorization", "Bearer wrong"}}, "{}", "application/json")->status,
            401);
  EXPECT_EQ(
      c.Post("/thing", {{"Authorization", "bearer s3cret"}}, "{}", "application/json")->status,
      200);
}

}  // namespace
}  // namespace limner::daemon
