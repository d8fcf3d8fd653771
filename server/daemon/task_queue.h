// The HTTP server's task queue: a thread pool that grows with the number of
// open connections.
#pragma once

#include <httplib.h>

#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <deque>
#include <functional>
#include <map>
#include <mutex>
#include <thread>
#include <vector>

namespace limner::daemon {

// httplib runs each connection, with all its keep-alive requests and the idle
// waits between them (up to the keep-alive timeout), on one task. With
// httplib::ThreadPool(n), n keep-alive clients hold all n workers and every
// further connection — an upload's too — waits in the queue until one of them
// goes idle long enough to be closed. This pool starts a worker whenever a
// task finds none idle, up to max_threads (beyond that tasks wait in the
// queue; nothing is dropped), and lets the workers above min_threads exit
// after idle_timeout without work.
class ElasticThreadPool : public httplib::TaskQueue {
 public:
  ElasticThreadPool(size_t min_threads, size_t max_threads,
                    std::chrono::milliseconds idle_timeout = std::chrono::seconds(30));
  ~ElasticThreadPool() override;

  void enqueue(std::function<void()> fn) override;
  void shutdown() override;

  struct Stats {
    size_t threads = 0;       // running workers
    size_t busy = 0;          // workers running a task
    size_t queued = 0;        // tasks waiting for a worker
    size_t peak_threads = 0;  // most workers at once so far
  };
  Stats stats() const;

 private:
  void Work(size_t id);
  void StartWorkerLocked();
  void JoinFinishedLocked(std::vector<std::thread>* out);

  const size_t min_threads_, max_threads_;
  const std::chrono::milliseconds idle_timeout_;
  mutable std::mutex mutex_;
  std::condition_variable cond_;
  std::deque<std::function<void()>> jobs_;
  std::map<size_t, std::thread> threads_;
  std::vector<size_t> finished_;  // ids of workers that exited, to join
  size_t next_id_ = 0, running_ = 0, idle_ = 0, peak_ = 0;
  bool shutdown_ = false;
};

// Lets at most `slots` requests run their handlers at once and queues the
// rest first come, first served. With one worker per connection, 200 clients
// would otherwise run 200 handlers on 2 cores at once: each takes 100x longer
// and the slowest take seconds. In a short FIFO queue every request waits
// about as long as the others, and the handlers (tile cache, SQLite) contend
// among a few threads only.
class RequestGate {
 public:
  explicit RequestGate(size_t slots);
  void Enter();  // blocks until a slot is free
  void Leave();

  class Scope {
   public:
    explicit Scope(RequestGate* gate) : gate_(gate) {
      if (gate_) gate_->Enter();
    }
    ~Scope() {
      if (gate_) gate_->Leave();
    }
    Scope(const Scope&) = delete;
    Scope& operator=(const Scope&) = delete;

   private:
    RequestGate* gate_;
  };

  struct Stats {
    size_t active = 0, waiting = 0;
  };
  Stats stats() const;

 private:
  struct Waiter {
    std::condition_variable cond;
    bool admitted = false;
  };
  const size_t slots_;
  mutable std::mutex mutex_;
  size_t active_ = 0;
  std::deque<Waiter*> waiting_;
};

}  // namespace limner::daemon
