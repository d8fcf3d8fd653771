#include "service/job_queue.h"

#include <algorithm>
#include <chrono>

#include "storage/errors.h"

namespace limner::service {
// The service layer is built on the tile store's types.
using namespace storage;  // NOLINT(build/namespaces)
namespace {

double Now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

constexpr const char* kJobColumns =
    "id, session, run, kind, image, image_index, state, progress, error, attempts, created, "
    "started, finished";

JobRow ReadJob(Statement& s) {
  JobRow j;
  j.id = s.ColumnInt(0);
  j.session = s.ColumnText(1);
  j.run = s.ColumnInt(2);
  j.kind = ParseJobKind(s.ColumnText(3));
  j.image = s.ColumnText(4);
  j.image_index = s.ColumnInt(5);
  j.state = ParseJobState(s.ColumnText(6));
  j.progress = s.ColumnDouble(7);
  j.error = s.ColumnText(8);
  j.attempts = s.ColumnInt(9);
  j.created = s.ColumnDouble(10);
  j.started = s.ColumnDouble(11);
  j.finished = s.ColumnDouble(12);
  return j;
}

}  // namespace

const char* JobKindName(JobKind kind) { return kind == JobKind::kMerge ? "merge" : "image"; }

const char* JobStateName(JobState state) {
  switch (state) {
    case JobState::kRunning:
      return "running";
    case JobState::kDone:
      return "done";
    case JobState::kFailed:
      return "failed";
    case JobState::kQueued:
      break;
  }
  return "queued";
}

JobKind ParseJobKind(const std::string& name) {
  if (name == "image") return JobKind::kImage;
  if (name == "merge") return JobKind::kMerge;
  throw InternalError("jobs table: unknown kind '" + name + "'");
}

JobState ParseJobState(const std::string& name) {
  for (JobState s : {JobState::kQueued, JobState::kRunning, JobState::kDone, JobState::kFailed})
    if (name == JobStateName(s)) return s;
  throw InternalError("jobs table: unknown state '" + name + "'");
}

JobQueue::JobQueue(Database& db) : db_(db) {
  Transaction t(db_);
  db_.Execute(R"(
    CREATE TABLE IF NOT EXISTS jobs (
      id INTEGER PRIMARY KEY AUTOINCREMENT, session TEXT NOT NULL, run INTEGER NOT NULL,
      kind TEXT NOT NULL, image TEXT NOT NULL DEFAULT '', image_index INTEGER NOT NULL DEFAULT -1,
      state TEXT NOT NULL DEFAULT 'queued', progress REAL NOT NULL DEFAULT 0,
      error TEXT NOT NULL DEFAULT '', attempts INTEGER NOT NULL DEFAULT 0,
      created REAL NOT NULL, started REAL NOT NULL DEFAULT 0, finished REAL NOT NULL DEFAULT 0);
    CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs (state, id);
    CREATE INDEX IF NOT EXISTS jobs_by_session ON jobs (session, run);
  )");
  t.Commit();
}

int64_t JobQueue::RequeueRunning() {
  Transaction t(db_);
  Statement s(db_, "UPDATE jobs SET state = 'queued', progress = 0 WHERE state = 'running'");
  s.Run();
  const int64_t n = db_.Changes();
  t.Commit();
  return n;
}

void JobQueue::EnqueueRun(const std::string& session, int64_t run,
                          const std::vector<std::string>& images) {
  {
    Transaction t(db_);
    Statement del(db_, "DELETE FROM jobs WHERE session = ?");
    del.Bind(1, session).Run();
    Statement ins(db_,
                  "INSERT INTO jobs (session, run, kind, image, image_index, created) "
                  "VALUES (?, ?, ?, ?, ?, ?)");
    const double now = Now();
    for (size_t i = 0; i < images.size(); ++i) {
      ins.Bind(1, session).Bind(2, run).Bind(3, std::string("image")).Bind(4, images[i]);
      ins.Bind(5, static_cast<int64_t>(i)).Bind(6, now).Run();
    }
    ins.Bind(1, session).Bind(2, run).Bind(3, std::string("merge")).Bind(4, std::string());
    ins.Bind(5, int64_t{-1}).Bind(6, now).Run();
    t.Commit();
  }
  Wake();
}

std::optional<JobRow> JobQueue::TryClaim() {
  Transaction t(db_);
  Statement s(db_, std::string(R"(
    UPDATE jobs SET state = 'running', started = ?, attempts = attempts + 1
    WHERE id = (
      SELECT j.id FROM jobs j WHERE j.state = 'queued' AND (j.kind = 'image' OR NOT EXISTS (
        SELECT 1 FROM jobs k WHERE k.session = j.session AND k.run = j.run AND k.kind = 'image'
          AND k.state IN ('queued', 'running')))
      ORDER BY j.id LIMIT 1)
    RETURNING )") + kJobColumns);
  s.Bind(1, Now());
  std::optional<JobRow> job;
  if (s.Step()) job = ReadJob(s);
  s.Reset();
  t.Commit();
  return job;
}

std::optional<JobRow> JobQueue::Claim(int timeout_ms) {
  uint64_t seen;
  {
    std::lock_guard<std::mutex> lock(wait_mutex_);
    seen = generation_;
  }
  if (auto job = TryClaim()) return job;
  std::unique_lock<std::mutex> lock(wait_mutex_);
  wake_.wait_for(lock, std::chrono::milliseconds(timeout_ms), [&] { return generation_ != seen; });
  return std::nullopt;
}

void JobQueue::Wake() {
  {
    std::lock_guard<std::mutex> lock(wait_mutex_);
    ++generation_;
  }
  wake_.notify_all();
}

void JobQueue::Finish(int64_t id, const std::string& error) {
  {
    std::lock_guard<std::recursive_mutex> lock(db_.mutex());
    Statement s(db_,
                "UPDATE jobs SET state = ?, error = ?, progress = 1, finished = ? "
                "WHERE id = ? AND state = 'running'");
    const JobState state = error.empty() ? JobState::kDone : JobState::kFailed;
    s.Bind(1, std::string(JobStateName(state))).Bind(2, error).Bind(3, Now());
    s.Bind(4, id).Run();
  }
  // A finished image job may make its run's merge job claimable.
  Wake();
}

void JobQueue::SetProgress(int64_t id, double progress) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, "UPDATE jobs SET progress = ? WHERE id = ? AND state = 'running'");
  s.Bind(1, std::clamp(progress, 0.0, 1.0)).Bind(2, id).Run();
}

void JobQueue::Cancel(const std::string& session) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, "DELETE FROM jobs WHERE session = ?");
  s.Bind(1, session).Run();
}

std::vector<JobRow> JobQueue::List(const std::string& session) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_,
              std::string("SELECT ") + kJobColumns + " FROM jobs WHERE session = ? ORDER BY id");
  s.Bind(1, session);
  std::vector<JobRow> out;
  while (s.Step()) out.push_back(ReadJob(s));
  return out;
}

JobCounts JobQueue::Count(const std::string& session) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, session.empty()
                       ? "SELECT state, COUNT(*) FROM jobs WHERE ?1 = ?1 GROUP BY state"
                       : "SELECT state, COUNT(*) FROM jobs WHERE session = ?1 GROUP BY state");
  s.Bind(1, session);
  JobCounts c;
  while (s.Step()) {
    const int64_t n = s.ColumnInt(1);
    switch (ParseJobState(s.ColumnText(0))) {
      case JobState::kQueued:
        c.queued = n;
        break;
      case JobState::kRunning:
        c.running = n;
        break;
      case JobState::kDone:
        c.done = n;
        break;
      case JobState::kFailed:
        c.failed = n;
        break;
    }
  }
  return c;
}

bool JobQueue::Busy(const std::string& session) {
  const JobCounts c = Count(session);
  return c.queued + c.running > 0;
}

}  // namespace limner::service
