// The persistent job queue: one "image" job per image of a processing run
// plus one "merge" job that becomes claimable only when every image job of
// its run has finished. State lives in SQLite, so queued work survives a
// restart, and a job that was running when the daemon died runs again.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "storage/sqlite_db.h"

namespace limner::service {

enum class JobKind { kImage, kMerge };
enum class JobState { kQueued, kRunning, kDone, kFailed };
// The spellings of the jobs table and the API: "image", "merge"; "queued",
// "running", "done", "failed". Parse* throw InternalError on others.
const char* JobKindName(JobKind kind);
const char* JobStateName(JobState state);
JobKind ParseJobKind(const std::string& name);
JobState ParseJobState(const std::string& name);

struct JobRow {
  int64_t id = 0;
  std::string session;
  int64_t run = 0;
  JobKind kind = JobKind::kImage;
  std::string image;  // file name, "" for merge
  int64_t image_index = -1;
  JobState state = JobState::kQueued;
  double progress = 0;
  std::string error;
  int64_t attempts = 0;
  double created = 0, started = 0, finished = 0;
};

struct JobCounts {
  int64_t queued = 0, running = 0, done = 0, failed = 0;
  int64_t total() const { return queued + running + done + failed; }
};

class JobQueue {
 public:
  explicit JobQueue(storage::Database& db);

  // After a crash: jobs left `running` go back to `queued`. Returns how many.
  int64_t RequeueRunning();
  // Replaces the session's jobs by a new run's (one transaction).
  void EnqueueRun(const std::string& session, int64_t run, const std::vector<std::string>& images);
  // Atomically claims the oldest claimable job; waits up to timeout_ms for one.
  std::optional<JobRow> Claim(int timeout_ms);
  void Finish(int64_t id, const std::string& error);  // done when error is empty, else failed
  // Progress of a running job, 0..1 (the job listing shows it).
  void SetProgress(int64_t id, double progress);
  void Cancel(const std::string& session);  // deletes the session's jobs
  void Wake();                              // stops Claim() waits (shutdown)

  std::vector<JobRow> List(const std::string& session);
  JobCounts Count(const std::string& session);  // "" = all sessions
  bool Busy(const std::string& session);        // queued or running jobs exist

 private:
  std::optional<JobRow> TryClaim();
  storage::Database& db_;
  std::mutex wait_mutex_;
  std::condition_variable wake_;
  uint64_t generation_ = 0;
};

}  // namespace limner::service
