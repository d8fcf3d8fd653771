// limnerd --data DIR --listen HOST:PORT [--threads N] [--cache-mb M] [--token-file F]
//         [--http-threads N] [--http-max-threads M] [--http-active K] [--listen-backlog B]
// The daemon: REST API over the session store, a persistent job queue run by
// --threads workers. Logs one line per request (with its id) to stderr.
#include <sys/socket.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <mutex>
#include <random>
#include <thread>

#include "engine/core/check.h"
#include "server/daemon/api_error.h"
#include "server/daemon/auth.h"
#include "server/daemon/byte_ranges.h"
#include "server/daemon/metrics.h"
#include "server/daemon/router.h"
#include "server/daemon/routes.h"
#include "server/daemon/task_queue.h"
#include "server/daemon/upload.h"
#include "service/session_store.h"
#include "storage/process_memory.h"

namespace limner::daemon {
namespace {

struct Flags {
  std::string data;
  std::string listen = "127.0.0.1:8080";
  int threads = 2;
  size_t cache_mb = 2048;
  std::string token_file;
  int http_threads = 16;       // HTTP workers kept running
  int http_max_threads = 512;  // HTTP workers at most (one per open connection)
  int listen_backlog = SOMAXCONN;
  int http_active = 0;  // GET/DELETE handlers running at once; 0 = 4 per core, at least 8
  uint64_t max_map_mb = 8192;
  uint64_t max_image_mb = 256;
  bool print_routes = false;
  std::string web_dir;  // "" = DefaultWebDir()
};

// The viewer as web/ builds it (web/dist) beside a build tree inside the
// source tree (build*/bin/limnerd), or installed under share/limner/web.
std::string DefaultWebDir() {
  std::error_code ec;
  const std::filesystem::path exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (ec) return "";
  const std::filesystem::path bin = exe.parent_path();
  for (const auto& candidate : {bin / "../../web/dist", bin / "../share/limner/web"})
    if (std::filesystem::is_regular_file(candidate / "index.html", ec))
      return std::filesystem::weakly_canonical(candidate, ec).string();
  return "";
}

// --web-dir names the built viewer (index.html and assets/). The source
// folder web/ is taken to mean its build, web/dist; a folder with neither
// is refused rather than served as a page that says the viewer is missing.
std::string WebDirFlag(const std::string& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (fs::is_regular_file(fs::path(dir) / "index.html", ec)) return dir;
  if (fs::is_regular_file(fs::path(dir) / "dist" / "index.html", ec)) return dir + "/dist";
  LIMNER_THROW("--web-dir " << dir
                            << ": no index.html there (nor in its dist/): build the viewer with "
                               "`npm run build` in web/ and give web/dist");
}

std::mutex log_mutex;
void LogLine(const std::string& line) {
  std::lock_guard<std::mutex> lock(log_mutex);
  std::fprintf(stderr, "%s\n", line.c_str());
}

std::string Timestamp() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  const int ms = static_cast<int>(
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000);
  char buf[64];
  std::tm tm;
  gmtime_r(&t, &tm);
  std::snprintf(buf, sizeof(buf), "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, ms);
  return buf;
}

void SplitListen(const std::string& listen, std::string* host, int* port) {
  const size_t colon = listen.rfind(':');
  LIMNER_CHECK(colon != std::string::npos && colon > 0 && colon + 1 < listen.size(),
               "--listen '" << listen << "' must be HOST:PORT");
  *host = listen.substr(0, colon);
  const std::string p = listen.substr(colon + 1);
  LIMNER_CHECK(p.find_first_not_of("0123456789") == std::string::npos && p.size() <= 5,
               "--listen '" << listen << "': port must be a number");
  *port = std::stoi(p);
  LIMNER_CHECK(*port >= 0 && *port <= 65535, "--listen: port out of range");
}

// httplib 0.11.4 listens with a backlog of 5 (CPPHTTPLIB_LISTEN_BACKLOG is
// compiled into Debian's libcpp-httplib, so defining it here changes
// nothing). When more connections arrive than the accept loop has taken,
// Linux drops the SYN (ListenOverflows in /proc/net/netstat) and the client
// retries after 1, 3, 7, 15 s: GETs stall for seconds and a client with a
// 10 s connect timeout (limner upload) fails without the daemon ever seeing
// the request. listen() again on a listening socket only resets its backlog
// on Linux; the kernel caps it at net.core.somaxconn.
void WidenListenBacklog(socket_t sock, int port, int backlog) {
  int listening = 0;
  socklen_t len = sizeof(listening);
  sockaddr_storage addr{};
  socklen_t addr_len = sizeof(addr);
  const bool ours = sock != INVALID_SOCKET &&
                    getsockopt(sock, SOL_SOCKET, SO_ACCEPTCONN, &listening, &len) == 0 &&
                    listening &&
                    getsockname(sock, reinterpret_cast<sockaddr*>(&addr), &addr_len) == 0 &&
                    ((addr.ss_family == AF_INET &&
                      ntohs(reinterpret_cast<sockaddr_in*>(&addr)->sin_port) == port) ||
                     (addr.ss_family == AF_INET6 &&
                      ntohs(reinterpret_cast<sockaddr_in6*>(&addr)->sin6_port) == port));
  if (!ours || ::listen(sock, backlog) != 0)
    LogLine(Timestamp() +
            " level=warn cannot widen the listen backlog: bursts of connections "
            "may be dropped");
}

// The access log line and the request metrics.
void LogRequest(Metrics& metrics, const httplib::Request& req, const httplib::Response& res) {
  RequestContext& rc = CurrentRequest();
  if (rc.id.empty()) rc.id = NewRequestId(), rc.route = "refused by the HTTP parser";
  const double seconds = rc.start > 0 ? NowSeconds() - rc.start : 0;
  metrics.RecordRequest(rc.route, req.method, res.status, seconds);
  char line[1024];
  std::snprintf(line, sizeof(line),
                "rid=%s remote=%s method=%s path=\"%s\" route=\"%s\" status=%d ms=%.1f",
                rc.id.c_str(), req.remote_addr.c_str(), req.method.c_str(),
                req.path.substr(0, 300).c_str(), rc.route.c_str(), res.status, seconds * 1000);
  LogLine(Timestamp() + " " + line);
}

void AddAllRoutes(Router& router, DaemonContext& context) {
  AddSessionRoutes(router, context);
  AddUploadRoutes(router, context);
  AddResultRoutes(router, context);
  AddSystemRoutes(router, context);
  AddTileRoutes(router, context);
}

// One worker per open connection (see ElasticThreadPool for why a fixed
// pool starves under keep-alive clients). httplib creates the queue inside
// listen_after_bind and deletes it when that returns; `pool` follows it.
void ConfigureWorkers(const Flags& flags, httplib::Server& server, Metrics& metrics,
                      RequestGate& gate, std::atomic<ElasticThreadPool*>& pool) {
  const size_t min_threads = static_cast<size_t>(flags.http_threads);
  const size_t max_threads =
      static_cast<size_t>(std::max(flags.http_max_threads, flags.http_threads));
  server.new_task_queue = [&pool, min_threads, max_threads] {
    auto* queue = new ElasticThreadPool(min_threads, max_threads);
    pool = queue;
    return queue;
  };
  metrics.AddGaugeSource([&pool, &gate] {
    std::vector<std::pair<std::string, double>> gauges;
    if (ElasticThreadPool* p = pool.load()) {
      const ElasticThreadPool::Stats s = p->stats();
      gauges = {{"limnerd_http_workers", s.threads},
                {"limnerd_http_workers_busy", s.busy},
                {"limnerd_http_workers_peak", s.peak_threads},
                {"limnerd_http_connections_queued", s.queued}};
    }
    const RequestGate::Stats g = gate.stats();
    gauges.push_back({"limnerd_http_handlers_active", g.active});
    gauges.push_back({"limnerd_http_handlers_waiting", g.waiting});
    return gauges;
  });
}

// Limits, sockets, timeouts and CORS headers of the HTTP server.
void ConfigureHttp(const DaemonContext& context, httplib::Server& server, socket_t& listen_socket) {
  // httplib checks Content-Length against this before any handler runs, and
  // its body reader stops there. The per-route limits (also without
  // Content-Length) are in upload.cc, which reads up to kDrainBytes past them
  // to answer 413 on a connection that stays usable: httplib's own limit must
  // not cut that read short.
  server.set_payload_max_length(std::max(context.max_map_bytes, context.max_image_bytes) +
                                kDrainBytes);
  // httplib's default also sets SO_REUSEPORT, which lets a second daemon
  // bind the same port and silently share its traffic. httplib calls this for
  // the listening socket only (accepted sockets do not get it); it is kept to
  // widen the listen backlog below.
  server.set_socket_options([&listen_socket](socket_t sock) {
    int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
    listen_socket = sock;
  });
  // Viewers fetch many small tiles over a few keep-alive connections:
  // without TCP_NODELAY, httplib's separate header and body writes meet the
  // peer's delayed ACK (40 ms a response), and httplib's default closes a
  // connection after 5 requests.
  server.set_tcp_nodelay(true);
  server.set_keep_alive_max_count(1000);
  // An idle keep-alive connection holds its worker this long; with one worker
  // per connection that costs a thread, not service for others.
  server.set_keep_alive_timeout(5);
  server.set_read_timeout(60, 0);
  server.set_write_timeout(60, 0);
  server.set_default_headers({
      {"Access-Control-Allow-Origin", "*"},
      {"Access-Control-Allow-Methods", "GET, POST, PUT, DELETE, OPTIONS"},
      {"Access-Control-Allow-Headers", "Authorization, Content-Type, Range"},
      {"Access-Control-Expose-Headers",
       "Content-Range, Content-Length, Accept-Ranges, X-Request-Id"},
      {"Access-Control-Max-Age", "600"},
  });
}

// Request ids, CORS preflight, JSON errors for httplib's own statuses, the
// exception guard and the access log.
void InstallHandlers(httplib::Server& server, Router& router, Metrics& metrics) {
  server.set_pre_routing_handler([](const httplib::Request& req, httplib::Response& res) {
    RequestContext& rc = CurrentRequest();
    rc.id = NewRequestId();
    rc.route = "unmatched";
    rc.start = NowSeconds();
    res.set_header("X-Request-Id", rc.id);
    if (req.method == "OPTIONS") {  // CORS preflight, for every path
      rc.route = "OPTIONS *";
      res.status = 204;
      return httplib::Server::HandlerResponse::Handled;
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });
  // Statuses httplib produces itself (unknown route, Content-Length over the
  // limit, malformed request) get the JSON error shape too.
  server.set_error_handler([&router](const httplib::Request& req, httplib::Response& res) {
    try {
      router.AnswerError(req, res);
    } catch (...) {  // a throw here would end the process
      res.set_content(R"({"error":{"code":"error","message":"request failed"}})",
                      "application/json");
    }
  });
  server.set_exception_handler([](const httplib::Request&, httplib::Response& res,
                                  std::exception_ptr ep) {
    try {
      if (ep) std::rethrow_exception(ep);
    } catch (const std::exception& e) {
      LogLine(Timestamp() + " rid=" + CurrentRequest().id + " level=error exception: " + e.what());
    } catch (...) {
      LogLine(Timestamp() + " rid=" + CurrentRequest().id + " level=error unknown exception");
    }
    res.status = 500;
    res.set_content(ErrorJson("internal", "internal error", CurrentRequest().id),
                    "application/json");
  });
  server.set_logger([&metrics](const httplib::Request& req, const httplib::Response& res) {
    try {
      LogRequest(metrics, req, res);
    } catch (...) {
    }
    CurrentRequest() = RequestContext();  // the thread's next request starts clean
  });
}

// Binds --listen (port 0: any free port) and returns the port.
int Bind(const Flags& flags, httplib::Server& server, const std::string& host, int port) {
  if (port == 0) {
    port = server.bind_to_any_port(host);
    LIMNER_CHECK(port > 0, "--listen " << flags.listen << ": cannot bind");
  } else {
    LIMNER_CHECK(server.bind_to_port(host, port),
                 "--listen " << flags.listen << ": cannot bind (address in use?)");
  }
  return port;
}

// Signals are taken by a thread of their own: httplib's stop() is not
// async-signal-safe.
void StopOnSignal(httplib::Server& server) {
  static sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  std::thread signal_thread([&server] {
    int sig = 0;
    sigwait(&signals, &sig);
    LogLine(Timestamp() + " signal " + std::to_string(sig) + ": shutting down");
    server.stop();
  });
  signal_thread.detach();
}

int Run(const Flags& flags) {
  httplib::Server server;
  DaemonContext context;
  const std::string token = flags.token_file.empty() ? "" : LoadToken(flags.token_file);
  Router router(&server, token);
  if (flags.print_routes) {
    AddAllRoutes(router, context);
    for (const RouteInfo& r : router.routes())
      std::printf("%s %s\n", r.method.c_str(), r.path.c_str());
    return 0;
  }
  LIMNER_CHECK(!flags.data.empty(), "--data DIR is required");
  LIMNER_CHECK(flags.threads >= 1, "--threads must be >= 1");
  std::string host;
  int port = 0;
  SplitListen(flags.listen, &host, &port);

  service::StoreOptions store_options;
  store_options.data_dir = flags.data;
  store_options.cache_mb = flags.cache_mb;
  store_options.threads = flags.threads;
  store_options.log = [](const std::string& line) { LogLine(Timestamp() + " " + line); };
  service::SessionStore store(store_options);
  Metrics metrics;
  context.store = &store;
  context.metrics = &metrics;
  context.max_map_bytes = flags.max_map_mb << 20;
  context.max_image_bytes = flags.max_image_mb << 20;
  context.max_text_bytes = 4 << 20;
  context.max_json_bytes = 1 << 20;
  context.web_dir = flags.web_dir.empty() ? DefaultWebDir() : WebDirFlag(flags.web_dir);
  const size_t active = flags.http_active > 0
                            ? static_cast<size_t>(flags.http_active)
                            : std::max<size_t>(8, 4 * std::thread::hardware_concurrency());
  RequestGate gate(active);
  router.set_gate(&gate);
  AddAllRoutes(router, context);
  router.AddFallbacks();

  std::atomic<ElasticThreadPool*> pool{nullptr};
  ConfigureWorkers(flags, server, metrics, gate, pool);
  socket_t listen_socket = INVALID_SOCKET;
  ConfigureHttp(context, server, listen_socket);
  InstallHandlers(server, router, metrics);
  port = Bind(flags, server, host, port);
  WidenListenBacklog(listen_socket, port, flags.listen_backlog);
  store.StartWorkers();
  StopOnSignal(server);
  LogLine(Timestamp() + " limnerd listening on " + host + ":" + std::to_string(port) +
          " data=" + flags.data + " threads=" + std::to_string(flags.threads) +
          (token.empty() ? "" : " auth=bearer") +
          (context.web_dir.empty() ? " web=none" : " web=" + context.web_dir));
  server.listen_after_bind();
  pool = nullptr;  // httplib has deleted it
  store.StopWorkers();
  LogLine(Timestamp() + " limnerd stopped");
  return 0;
}

}  // namespace
}  // namespace limner::daemon

int main(int argc, char** argv) {
  limner::storage::ConfigureAllocatorForLargeMaps();
  // Blocked before any thread starts, so every thread inherits the mask and
  // only the signal thread receives them.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  std::signal(SIGPIPE, SIG_IGN);

  limner::daemon::Flags flags;
  CLI::App app{"limnerd: the Limner daemon (REST API, persistent job queue)"};
  app.add_option("--data", flags.data, "data directory (catalog and sessions)");
  app.add_option("--listen", flags.listen, "HOST:PORT to listen on (port 0: any free port)");
  app.add_option("--threads", flags.threads, "job worker threads")->check(CLI::PositiveNumber);
  app.add_option("--cache-mb", flags.cache_mb,
                 "tile-cache budget in MB, shared by the open sessions");
  app.add_option("--token-file", flags.token_file,
                 "file whose first line is the bearer token state-changing requests need");
  app.add_option("--http-threads", flags.http_threads, "HTTP worker threads kept running")
      ->check(CLI::PositiveNumber);
  app.add_option("--http-max-threads", flags.http_max_threads,
                 "HTTP worker threads at most: one per open connection up to this, then "
                 "connections wait for a free worker")
      ->check(CLI::PositiveNumber);
  app.add_option("--http-active", flags.http_active,
                 "GET/DELETE handlers running at once, the others wait their turn (default 4 "
                 "per core, at least 8)")
      ->check(CLI::PositiveNumber);
  app.add_option("--listen-backlog", flags.listen_backlog,
                 "connections the kernel queues before the daemon accepts them (capped by "
                 "net.core.somaxconn)")
      ->check(CLI::PositiveNumber);
  app.add_option("--max-map-mb", flags.max_map_mb, "largest map upload (MiB)");
  app.add_option("--max-image-mb", flags.max_image_mb, "largest image upload (MiB)");
  app.add_option("--web-dir", flags.web_dir,
                 "the built web viewer (default: web/dist of the source tree beside the binary)");
  app.add_flag("--print-routes", flags.print_routes, "print the route table and exit");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  try {
    return limner::daemon::Run(flags);
  } catch (const limner::Error& e) {
    std::fprintf(stderr, "limnerd: error: %s\n", limner::daemon::ClientMessage(e.what()).c_str());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "limnerd: internal error: %s\n", e.what());
    return 1;
  }
}
