// Registers routes on the httplib server from their OpenAPI path templates
// ("/api/v1/sessions/{sid}") and keeps the table, so api/openapi.yaml can be
// checked against exactly what the daemon serves. Every handler runs inside
// one try/catch that turns exceptions into JSON errors: nothing internal
// reaches the client, and one bad request cannot hurt another.
#pragma once

#include <httplib.h>

#include <functional>
#include <regex>
#include <string>
#include <vector>

namespace limner::daemon {

class RequestGate;

struct RouteInfo {
  std::string method;  // GET, POST, PUT, DELETE
  std::string path;    // OpenAPI template
};

// reader is non-null for methods with a body (POST, PUT): handlers stream it.
using RouteHandler = std::function<void(const httplib::Request&, httplib::Response&,
                                        const httplib::ContentReader* reader)>;

// With a token, every POST, PUT and DELETE route checks it before running;
// the check lives here rather than in httplib's pre-routing hook so that a
// refused upload's body is still drained (see upload.cc).
class Router {
 public:
  explicit Router(httplib::Server* server, std::string token = "")
      : server_(server), token_(std::move(token)) {}
  // GET and DELETE handlers added after this run inside the gate (uploads do
  // not: a slow client sending a map would hold a slot for minutes).
  void set_gate(RequestGate* gate) { gate_ = gate; }
  void Add(const std::string& method, const std::string& path, RouteHandler handler);
  // Catch-alls for POST, PUT, PATCH and DELETE: call once, after every Add.
  void AddFallbacks();
  const std::vector<RouteInfo>& routes() const { return routes_; }
  // The methods whose routes match `path` ("" when none does): the Allow
  // header of a 405.
  std::string AllowedMethods(const std::string& path) const;
  // The JSON error body of a status httplib produced itself (unknown route,
  // Content-Length over the limit, a malformed request or Range): 405 with
  // Allow where another method serves the path. The server's error handler.
  void AnswerError(const httplib::Request& req, httplib::Response& res) const;

 private:
  httplib::Server* server_;
  std::string token_;
  RequestGate* gate_ = nullptr;
  std::vector<RouteInfo> routes_;
  std::vector<std::regex> patterns_;  // one per route
};

// Per request, on the worker thread that serves it (httplib runs the
// pre-routing handler, the route and the logger on one thread).
struct RequestContext {
  std::string id;
  std::string route = "unmatched";
  double start = 0;
};
RequestContext& CurrentRequest();
// A request id unique in this process ("3fa2c1-17").
std::string NewRequestId();
// Steady-clock seconds, for request timing.
double NowSeconds();

// Reads and drops what is left of a body (up to a cap) so that the
// connection stays in sync for the client's next request.
void DrainBody(const httplib::ContentReader& reader);

void SendJson(httplib::Response& res, int status, const std::string& body);
void SendError(httplib::Response& res, int status, const std::string& code,
               const std::string& message);

}  // namespace limner::daemon
