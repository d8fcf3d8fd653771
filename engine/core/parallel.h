// A minimal parallel-for over index ranges with std::thread. Work is handed
// out in blocks from an atomic counter so uneven blocks balance out.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstddef>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

namespace limner {

inline int ResolveThreads(int threads) {
  if (threads > 0) return threads;
  return std::max(1u, std::thread::hardware_concurrency());
}

// fn(begin, end) runs on blocks of at most `block` indices. The first
// exception thrown by any block is rethrown on the calling thread.
template <typename Fn>
void ParallelFor(size_t n, int threads, Fn&& fn, size_t block = 4096) {
  const int t =
      std::min<size_t>(ResolveThreads(threads), std::max<size_t>(1, (n + block - 1) / block));
  if (t <= 1) {
    for (size_t b = 0; b < n; b += block) fn(b, std::min(n, b + block));
    return;
  }
  std::atomic<size_t> next{0};
  std::exception_ptr error;
  std::mutex error_mutex;
  auto worker = [&] {
    for (;;) {
      const size_t b = next.fetch_add(block);
      if (b >= n) return;
      try {
        fn(b, std::min(n, b + block));
      } catch (...) {
        std::lock_guard<std::mutex> lock(error_mutex);
        if (!error) error = std::current_exception();
        next.store(n);
      }
    }
  };
  std::vector<std::thread> pool;
  for (int i = 0; i < t; ++i) pool.emplace_back(worker);
  for (auto& th : pool) th.join();
  if (error) std::rethrow_exception(error);
}

// fn(i) for every i in [0, n), one index at a time handed to the next free
// worker: for few, uneven tasks (image renders, rows of a table).
template <typename Fn>
void ParallelForEach(size_t n, int threads, Fn&& fn) {
  ParallelFor(
      n, threads,
      [&fn](size_t begin, size_t end) {
        for (size_t i = begin; i < end; ++i) fn(i);
      },
      1);
}

}  // namespace limner
