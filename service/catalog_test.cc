#include "service/catalog.h"

#include <gtest/gtest.h>

#include "service/job_queue.h"
#include "storage/sqlite_db.h"
#include "tests/support/temp_dir.h"

namespace limner::service {
namespace {

using limner::testing::TempDir;

SessionRow NewSession(const std::string& id) {
  SessionRow row;
  row.id = id;
  row.name = "site " + id;
  row.created = 1.5;
  return row;
}

TEST(Catalog, SessionLifecycleIsRecorded) {
  TempDir dir;
  storage::Database db(dir.path() + "/catalog.sqlite");
  Catalog catalog(db);
  JobQueue queue(db);  // the jobs table: a session is deleted with its jobs
  queue.EnqueueRun("a", 1, {"x.jpg"});
  catalog.CreateSession(NewSession("a"));
  catalog.CreateSession(NewSession("b"));
  EXPECT_EQ(catalog.ListSessions().size(), 2u);
  std::optional<SessionRow> a = catalog.FindSession("a");
  ASSERT_TRUE(a);
  EXPECT_EQ(a->name, "site a");
  EXPECT_EQ(a->result, RunResult::kNone);
  EXPECT_TRUE(a->map_format.empty());

  catalog.SetMap("a", "pcd", 1234);
  catalog.StartRun("a", 1, R"({"refine":true})");
  catalog.SetResult("a", RunResult::kDone, "", 1000);
  a = catalog.FindSession("a");
  EXPECT_EQ(a->map_format, "pcd");
  EXPECT_EQ(a->points, 1234);
  EXPECT_EQ(a->run, 1);
  EXPECT_EQ(a->result, RunResult::kDone);
  EXPECT_EQ(a->colored, 1000);
  // A new run clears the last result.
  catalog.StartRun("a", 2, "{}");
  a = catalog.FindSession("a");
  EXPECT_EQ(a->result, RunResult::kNone);
  EXPECT_EQ(a->colored, 0);
  catalog.SetResult("a", RunResult::kFailed, "merge: disk full", 0);
  EXPECT_EQ(catalog.FindSession("a")->result_error, "merge: disk full");

  catalog.DeleteSession("a");
  EXPECT_FALSE(catalog.FindSession("a"));
  EXPECT_TRUE(queue.List("a").empty());
  EXPECT_TRUE(catalog.FindSession("b"));
}

TEST(Catalog, ImagesKeepTheirUploadOrderWhenReplaced) {
  TempDir dir;
  storage::Database db(dir.path() + "/catalog.sqlite");
  Catalog catalog(db);
  catalog.CreateSession(NewSession("s"));
  for (const char* name : {"c.jpg", "a.jpg", "b.jpg"}) {
    ImageRow image;
    image.filename = name;
    catalog.PutImage("s", image);
  }
  ImageRow replaced;
  replaced.filename = "a.jpg";
  replaced.camera = "front";
  replaced.has_timestamp = true;
  replaced.timestamp = 12.25;
  catalog.PutImage("s", replaced);
  const std::vector<ImageRow> images = catalog.ListImages("s");
  ASSERT_EQ(images.size(), 3u);
  EXPECT_EQ(images[0].filename, "c.jpg");
  EXPECT_EQ(images[1].filename, "a.jpg");
  EXPECT_EQ(images[1].camera, "front");
  EXPECT_DOUBLE_EQ(images[1].timestamp, 12.25);
  EXPECT_EQ(images[2].filename, "b.jpg");

  catalog.PutCamera("s", {"front", 1920, 1200});
  catalog.PutCamera("s", {"front", 1440, 1080});
  const std::vector<CameraRow> cameras = catalog.ListCameras("s");
  ASSERT_EQ(cameras.size(), 1u);
  EXPECT_EQ(cameras[0].width, 1440);
  // Other sessions see none of it.
  catalog.CreateSession(NewSession("t"));
  EXPECT_TRUE(catalog.ListImages("t").empty());
}

TEST(Catalog, RunResultNamesRoundTrip) {
  for (RunResult r : {RunResult::kNone, RunResult::kDone, RunResult::kFailed})
    EXPECT_EQ(ParseRunResult(RunResultName(r)), r);
  EXPECT_THROW(ParseRunResult("maybe"), std::exception);
}

}  // namespace
}  // namespace limner::service
