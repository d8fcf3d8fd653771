#include "server/daemon/task_queue.h"

#include <algorithm>

namespace limner::daemon {

ElasticThreadPool::ElasticThreadPool(size_t min_threads, size_t max_threads,
                                     std::chrono::milliseconds idle_timeout)
    : min_threads_(std::max<size_t>(1, min_threads)),
      max_threads_(std::max(max_threads, std::max<size_t>(1, min_threads))),
      idle_timeout_(idle_timeout) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (size_t i = 0; i < min_threads_; ++i) StartWorkerLocked();
}

ElasticThreadPool::~ElasticThreadPool() { shutdown(); }

void ElasticThreadPool::StartWorkerLocked() {
  const size_t id = next_id_++;
  threads_.emplace(id, std::thread([this, id] { Work(id); }));
  peak_ = std::max(peak_, ++running_);
  // Counted idle from now on, not from when it first runs: on a loaded machine
  // a new thread may wait for a CPU while more tasks arrive, and counting it
  // busy until then would start one more thread per task meanwhile.
  ++idle_;
}

void ElasticThreadPool::JoinFinishedLocked(std::vector<std::thread>* out) {
  for (size_t id : finished_) {
    auto it = threads_.find(id);
    out->push_back(std::move(it->second));
    threads_.erase(it);
  }
  finished_.clear();
}

void ElasticThreadPool::enqueue(std::function<void()> fn) {
  std::vector<std::thread> done;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (shutdown_) return;  // httplib enqueues only before it shuts the queue down
    jobs_.push_back(std::move(fn));
    // idle_ counts workers that were notified or started but have not taken a
    // task yet, so compare it with all queued tasks: each needs its own.
    if (jobs_.size() > idle_ && running_ < max_threads_) StartWorkerLocked();
    JoinFinishedLocked(&done);
  }
  cond_.notify_one();
  for (std::thread& t : done) t.join();  // they have left Work(): joins at once
}

void ElasticThreadPool::Work(size_t id) {
  std::unique_lock<std::mutex> lock(mutex_);
  for (;;) {  // idle_ counts this worker while it is not running a task
    const bool woken =
        cond_.wait_for(lock, idle_timeout_, [this] { return !jobs_.empty() || shutdown_; });
    if (jobs_.empty()) {
      if (shutdown_) break;
      // Idle for idle_timeout_: leave if the pool stays at its minimum without us.
      if (!woken && running_ > min_threads_) break;
      continue;
    }
    std::function<void()> fn = std::move(jobs_.front());
    jobs_.pop_front();
    --idle_;
    lock.unlock();
    fn();
    fn = nullptr;  // the connection's state goes before the worker waits again
    lock.lock();
    ++idle_;
  }
  --idle_;
  --running_;
  finished_.push_back(id);
}

void ElasticThreadPool::shutdown() {
  std::map<size_t, std::thread> threads;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (shutdown_ && threads_.empty()) return;
    shutdown_ = true;
    threads.swap(threads_);
    finished_.clear();
  }
  // Workers finish the queued connections first (as httplib::ThreadPool does).
  cond_.notify_all();
  for (auto& [id, t] : threads) t.join();
}

ElasticThreadPool::Stats ElasticThreadPool::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  Stats s;
  s.threads = running_;
  s.busy = s.threads - std::min(s.threads, idle_);
  s.queued = jobs_.size();
  s.peak_threads = peak_;
  return s;
}

RequestGate::RequestGate(size_t slots) : slots_(std::max<size_t>(1, slots)) {}

void RequestGate::Enter() {
  std::unique_lock<std::mutex> lock(mutex_);
  if (active_ < slots_ && waiting_.empty()) {
    ++active_;
    return;
  }
  Waiter self;
  waiting_.push_back(&self);
  self.cond.wait(lock, [&self] { return self.admitted; });
}

void RequestGate::Leave() {
  std::lock_guard<std::mutex> lock(mutex_);
  if (waiting_.empty()) {
    --active_;
    return;
  }
  // The slot passes straight to the longest waiter: first come, first served.
  Waiter* next = waiting_.front();
  waiting_.pop_front();
  next->admitted = true;
  next->cond.notify_one();
}

RequestGate::Stats RequestGate::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return {active_, waiting_.size()};
}

}  // namespace limner::daemon
