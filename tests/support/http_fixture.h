// An httplib server on a free loopback port, served on its own thread, with
// a Router on it, for unit tests of the daemon's HTTP plumbing: routes are
// added first, then Start() listens and Client() talks to it.
#pragma once

#include <httplib.h>

#include <memory>
#include <string>
#include <thread>

#include "server/daemon/router.h"

namespace limner::testing {

class HttpFixture {
 public:
  explicit HttpFixture(std::string token = "") : router_(&server_, std::move(token)) {}
  ~HttpFixture() {
    server_.stop();
    if (thread_.joinable()) thread_.join();
  }
  daemon::Router& router() { return router_; }
  httplib::Server& server() { return server_; }

  void Start() {
    router_.AddFallbacks();
    server_.set_error_handler([this](const httplib::Request& req, httplib::Response& res) {
      router_.AnswerError(req, res);
    });
    port_ = server_.bind_to_any_port("127.0.0.1");
    thread_ = std::thread([this] { server_.listen_after_bind(); });
  }
  httplib::Client Client() const {
    httplib::Client client("127.0.0.1", port_);
    client.set_read_timeout(10, 0);
    return client;
  }
  int port() const { return port_; }

 private:
  httplib::Server server_;
  daemon::Router router_;
  std::thread thread_;
  int port_ = 0;
};

}  // namespace limner::testing
