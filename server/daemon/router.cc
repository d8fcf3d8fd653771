#include "server/daemon/router.h"

#include <atomic>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <random>
#include <regex>

#include "engine/core/check.h"
#include "server/daemon/api_error.h"
#include "server/daemon/auth.h"
#include "server/daemon/byte_ranges.h"
#include "server/daemon/task_queue.h"
#include "server/daemon/upload.h"
#include "storage/errors.h"

namespace limner::daemon {
namespace {

// {sid} and {source_index} are one path segment; {name} and {filename} take
// the rest of the path so that names with slashes reach the handler and get
// a 400 naming them instead of a bare 404.
std::string ToRegex(const std::string& path) {
  std::string out;
  for (size_t i = 0; i < path.size(); ++i) {
    if (path[i] == '{') {
      const size_t end = path.find('}', i);
      const std::string name = path.substr(i + 1, end - i - 1);
      out += (name == "name" || name == "filename") ? "(.+)" : "([^/]+)";
      i = end;
    } else if (std::string(".+*?()[]^$|\\").find(path[i]) != std::string::npos) {
      out += '\\';
      out += path[i];
    } else {
      out += path[i];
    }
  }
  return out;
}

}  // namespace

double NowSeconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

std::string NewRequestId() {
  static std::atomic<uint64_t> counter{0};
  static const std::string prefix = [] {
    std::random_device rd;
    char buf[16];
    std::snprintf(buf, sizeof(buf), "%06x", rd() & 0xffffff);
    return std::string(buf);
  }();
  return prefix + "-" + std::to_string(++counter);
}

RequestContext& CurrentRequest() {
  thread_local RequestContext context;
  return context;
}

std::string ErrorJson(const std::string& code, const std::string& message,
                      const std::string& request_id) {
  nlohmann::json j = {{"error", {{"code", code}, {"message", message}}}};
  if (!request_id.empty()) j["error"]["request_id"] = request_id;
  // Messages quote what the client sent (a path, a header): bytes that are
  // not UTF-8 are replaced, never thrown on (a throw here ends the process).
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

std::string ClientMessage(const std::string& what) { return storage::UserMessage(what); }

void DrainBody(const httplib::ContentReader& reader) {
  uint64_t total = 0;
  reader([&](const char*, size_t length) {
    total += length;
    return total <= kDrainBytes;
  });
}

void SendJson(httplib::Response& res, int status, const std::string& body) {
  res.status = status;
  res.set_content(body, "application/json");
}

void SendError(httplib::Response& res, int status, const std::string& code,
               const std::string& message) {
  res.status = status;
  res.set_content(ErrorJson(code, message, CurrentRequest().id), "application/json");
}

void Router::AddFallbacks() {
  // After every route: a body-carrying request no route took is answered at
  // once (404, or 405 when another method serves the path) after its body is
  // drained, instead of httplib reading a length-less body until the read
  // timeout or a large one into memory.
  const auto fallback = [](const httplib::Request& req, httplib::Response& res,
                           const httplib::ContentReader& reader) {
    if (HasBody(req)) DrainBody(reader);
    res.status = 404;  // the error handler turns it into 405 where a path is served
  };
  server_->Post(".*", fallback);
  server_->Put(".*", fallback);
  server_->Patch(".*", fallback);
  server_->Delete(".*", fallback);
}

std::string Router::AllowedMethods(const std::string& path) const {
  std::string allowed;
  for (size_t i = 0; i < routes_.size(); ++i) {
    if (!std::regex_match(path, patterns_[i])) continue;
    const std::string& m = routes_[i].method;
    if (allowed.find(m) == std::string::npos) allowed += (allowed.empty() ? "" : ", ") + m;
  }
  return allowed.empty() ? allowed : allowed + ", OPTIONS";
}

void Router::Add(const std::string& method, const std::string& path, RouteHandler handler) {
  routes_.push_back({method, path});
  const std::string route = method + " " + path;
  const std::string token = token_;
  RequestGate* gate = (method == "GET" || method == "DELETE") ? gate_ : nullptr;
  auto run = [route, handler, token, gate](const httplib::Request& req, httplib::Response& res,
                                           const httplib::ContentReader* reader) {
    CurrentRequest().route = route;
    const RequestGate::Scope slot(gate);
    try {
      if (!token.empty() && ChangesState(req.method) &&
          !BearerMatches(req.get_header_value("Authorization"), token)) {
        res.set_header("WWW-Authenticate", "Bearer");
        throw ApiError(
            401, "unauthorized",
            req.has_header("Authorization")
                ? "wrong bearer token"
                : "this daemon requires 'Authorization: Bearer <token>' for " + req.method);
      }
      handler(req, res, reader);
    } catch (const ApiError& e) {
      SendError(res, e.status(), e.code(), e.what());
      if (e.status() == 413) res.set_header("Connection", "close");
    } catch (const storage::NotFound& e) {
      SendError(res, 404, "not_found", ClientMessage(e.what()));
    } catch (const storage::Conflict& e) {
      SendError(res, 409, "conflict", ClientMessage(e.what()));
    } catch (const Error& e) {
      SendError(res, 400, "bad_request", ClientMessage(e.what()));
    } catch (const std::exception& e) {
      std::fprintf(stderr, "rid=%s level=error route=\"%s\" internal error: %s\n",
                   CurrentRequest().id.c_str(), route.c_str(), e.what());
      SendError(res, 500, "internal",
                "internal error (see the daemon log, request id " + CurrentRequest().id + ")");
    }
    // A body the route did not send through SendRanged (JSON, errors) is
    // served whole whatever the Range asked (RFC 9110 allows ignoring it).
    IgnoreRanges(req);
  };
  const std::string pattern = ToRegex(path);
  patterns_.emplace_back(pattern);
  if (method == "GET") {
    server_->Get(pattern, [run](const httplib::Request& req, httplib::Response& res) {
      run(req, res, nullptr);
    });
  } else if (method == "POST" || method == "PUT" || method == "DELETE") {
    auto with_body = [run](const httplib::Request& req, httplib::Response& res,
                           const httplib::ContentReader& reader) {
      bool consumed = false;
      const httplib::ContentReader tracked(
          [&](httplib::ContentReceiver receiver) {
            consumed = true;
            return reader(std::move(receiver));
          },
          [&](httplib::MultipartContentHeader header, httplib::ContentReceiver receiver) {
            consumed = true;
            return reader(std::move(header), std::move(receiver));
          });
      run(req, res, &tracked);
      // Refused before reading (401, 404, 409, bad query): drop the body.
      if (!consumed && HasBody(req)) DrainBody(reader);
    };
    // DELETE too: httplib reads a DELETE body whole into memory before
    // routing unless a content-reader handler takes it.
    if (method == "POST")
      server_->Post(pattern, with_body);
    else if (method == "PUT")
      server_->Put(pattern, with_body);
    else
      server_->Delete(pattern, with_body);
  } else {
    LIMNER_THROW("router: unsupported method " << method);
  }
}

// The JSON error body of a status httplib produced itself (unknown route,
// Content-Length over the limit, a malformed request or Range).
void Router::AnswerError(const httplib::Request& req, httplib::Response& res) const {
  // httplib answers some requests before the pre-routing handler runs (a
  // malformed request line or Range header): give those their own id.
  RequestContext& rc = CurrentRequest();
  if (rc.id.empty()) {
    rc.id = NewRequestId();
    rc.route = "refused by the HTTP parser";
    rc.start = NowSeconds();
    res.set_header("X-Request-Id", rc.id);
  }
  IgnoreRanges(req);
  if (!res.body.empty()) return;
  // A path some route serves, asked with a method it does not take: 405
  // with the methods it does. A malformed request stays 400.
  std::string allowed = AllowedMethods(req.path);
  if (allowed.find("GET") != std::string::npos) allowed.insert(allowed.find("GET") + 3, ", HEAD");
  const std::string& m = req.method;
  const bool takes = (", " + allowed + ",").find(", " + m + ",") != std::string::npos;
  const bool known =
      m == "GET" || m == "HEAD" || m == "POST" || m == "PUT" || m == "DELETE" || m == "OPTIONS";
  if (!allowed.empty() && !takes && (res.status == 404 || (res.status == 400 && !known)))
    res.status = 405;
  if (res.status == 405) res.set_header("Allow", allowed);
  std::string code = "error", message = "request failed";
  if (res.status == 404)
    code = "not_found", message = "no route for " + m.substr(0, 40) + " " + req.path.substr(0, 300);
  if (res.status == 405)
    code = "method_not_allowed", message = m.substr(0, 40) + " is not allowed on " +
                                           req.path.substr(0, 300) + " (it takes " + allowed + ")";
  if (res.status == 413) code = "payload_too_large", message = "request body exceeds the limit";
  if (res.status == 400) code = "bad_request", message = "malformed request";
  if (res.status == 416)
    code = "range_not_satisfiable",
    message = "malformed Range header '" + req.get_header_value("Range").substr(0, 200) +
              "' (expected bytes=FIRST-LAST, bytes=FIRST- or bytes=-SUFFIX)";
  res.set_content(ErrorJson(code, message, rc.id), "application/json");
}

}  // namespace limner::daemon
