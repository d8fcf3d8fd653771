// A minimal parallel-for over task indices with std::thread: tasks are handed
// out dynamically, the first exception thrown by any task is rethrown.
#pragma once

#include <functional>

namespace limner::synth {

// 0 = std::thread::hardware_concurrency(); always at least 1.
int ResolveThreads(int requested);

// Runs fn(task, worker) for task in [0, tasks) on `threads` workers
// (worker in [0, threads)). Returns when all tasks are done.
void ParallelFor(int tasks, int threads, const std::function<void(int task, int worker)>& fn);

}  // namespace limner::synth
