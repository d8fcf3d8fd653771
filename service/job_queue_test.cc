#include "service/job_queue.h"

#include <gtest/gtest.h>

#include <atomic>
#include <set>
#include <thread>

#include "storage/sqlite_db.h"
#include "tests/support/temp_dir.h"

namespace limner::service {
namespace {

using limner::testing::TempDir;

struct QueueFixture {
  TempDir dir;
  storage::Database db{dir.path() + "/catalog.sqlite"};
  JobQueue queue{db};
};

TEST(JobQueue, MergeWaitsForEveryImageJobOfItsRun) {
  QueueFixture f;
  f.queue.EnqueueRun("s1", 1, {"a.jpg", "b.jpg"});
  std::optional<JobRow> a = f.queue.Claim(0), b = f.queue.Claim(0);
  ASSERT_TRUE(a && b);
  EXPECT_EQ(a->kind, JobKind::kImage);
  EXPECT_EQ(b->kind, JobKind::kImage);
  EXPECT_EQ(std::set<std::string>({a->image, b->image}), std::set<std::string>({"a.jpg", "b.jpg"}));
  EXPECT_EQ(a->state, JobState::kRunning);
  EXPECT_EQ(a->attempts, 1);
  // The merge job is not claimable while an image job runs.
  EXPECT_FALSE(f.queue.Claim(0));
  f.queue.Finish(a->id, "");
  EXPECT_FALSE(f.queue.Claim(0));
  f.queue.Finish(b->id, "decode failed");  // a failed image job still lets the merge run
  std::optional<JobRow> merge = f.queue.Claim(0);
  ASSERT_TRUE(merge);
  EXPECT_EQ(merge->kind, JobKind::kMerge);
  EXPECT_EQ(merge->image_index, -1);
  const JobCounts c = f.queue.Count("s1");
  EXPECT_EQ(c.done, 1);
  EXPECT_EQ(c.failed, 1);
  EXPECT_EQ(c.running, 1);
  EXPECT_TRUE(f.queue.Busy("s1"));
  f.queue.Finish(merge->id, "");
  EXPECT_FALSE(f.queue.Busy("s1"));
  for (const JobRow& j : f.queue.List("s1"))
    if (j.image == "b.jpg") {
      EXPECT_EQ(j.error, "decode failed");
    }
}

TEST(JobQueue, RunningJobsAreRequeuedAfterACrash) {
  TempDir dir;
  const std::string path = dir.path() + "/catalog.sqlite";
  {
    storage::Database db(path);
    JobQueue queue(db);
    queue.EnqueueRun("s1", 1, {"a.jpg"});
    ASSERT_TRUE(queue.Claim(0));  // then the process "dies" with it running
  }
  storage::Database db(path);
  JobQueue queue(db);
  EXPECT_EQ(queue.RequeueRunning(), 1);
  std::optional<JobRow> again = queue.Claim(0);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->image, "a.jpg");
  EXPECT_EQ(again->attempts, 2);
}

TEST(JobQueue, ANewRunReplacesTheSessionsJobsOnly) {
  QueueFixture f;
  f.queue.EnqueueRun("s1", 1, {"a.jpg"});
  f.queue.EnqueueRun("s2", 1, {"x.jpg"});
  f.queue.EnqueueRun("s1", 2, {"a.jpg", "b.jpg"});
  EXPECT_EQ(f.queue.List("s1").size(), 3u);  // two images + merge of run 2
  for (const JobRow& j : f.queue.List("s1")) EXPECT_EQ(j.run, 2);
  EXPECT_EQ(f.queue.List("s2").size(), 2u);
  f.queue.Cancel("s1");
  EXPECT_TRUE(f.queue.List("s1").empty());
  EXPECT_EQ(f.queue.Count("").total(), 2);
}

TEST(JobQueue, EachJobIsClaimedOnceUnderConcurrentWorkers) {
  QueueFixture f;
  std::vector<std::string> images;
  for (int i = 0; i < 40; ++i) images.push_back("img" + std::to_string(i) + ".jpg");
  f.queue.EnqueueRun("s1", 1, images);
  std::mutex m;
  std::multiset<int64_t> claimed;
  std::vector<std::thread> workers;
  for (int w = 0; w < 4; ++w)
    workers.emplace_back([&] {
      while (std::optional<JobRow> job = f.queue.Claim(50)) {
        {
          std::lock_guard<std::mutex> lock(m);
          claimed.insert(job->id);
        }
        f.queue.Finish(job->id, "");
      }
    });
  for (auto& t : workers) t.join();
  EXPECT_EQ(claimed.size(), 41u);  // 40 images and the merge
  for (int64_t id : claimed) EXPECT_EQ(claimed.count(id), 1u) << "job " << id;
  EXPECT_EQ(f.queue.Count("s1").done, 41);
}

TEST(JobQueue, NamesRoundTripAndUnknownOnesAreRefused) {
  for (JobState s : {JobState::kQueued, JobState::kRunning, JobState::kDone, JobState::kFailed})
    EXPECT_EQ(ParseJobState(JobStateName(s)), s);
  EXPECT_EQ(ParseJobKind("merge"), JobKind::kMerge);
  EXPECT_THROW(ParseJobState("paused"), std::exception);
  EXPECT_THROW(ParseJobKind(""), std::exception);
}

}  // namespace
}  // namespace limner::service
