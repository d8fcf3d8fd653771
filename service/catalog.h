// The SQLite catalog of sessions, their cameras and images. File contents
// live in the session directories; the catalog holds what lists and status
// queries need, so a tile store can later replace the directories alone.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "storage/sqlite_db.h"

namespace limner::service {

// The outcome of a session's last run: none yet (or one under way), done,
// failed. "none" | "done" | "failed" in the sessions table.
enum class RunResult { kNone, kDone, kFailed };
const char* RunResultName(RunResult result);
// Throws InternalError on another spelling.
RunResult ParseRunResult(const std::string& name);

struct SessionRow {
  std::string id;
  std::string name;
  double created = 0;
  std::string map_format;  // "" until a map is uploaded
  int64_t points = 0;
  bool has_trajectory = false;
  bool has_extrinsic = false;
  int64_t run = 0;      // processing runs started so far
  std::string options;  // JSON of the current run's options
  RunResult result = RunResult::kNone;
  std::string result_error;
  int64_t colored = 0;
};

struct CameraRow {
  std::string name;
  int width = 0, height = 0;
};

struct ImageRow {
  int64_t seq = 0;  // upload order: the image's index in the session's list
  std::string filename;
  std::string camera;  // "" = the session's only camera
  bool has_timestamp = false;
  double timestamp = 0;
  std::string pose;  // "" or "tx,ty,tz,qx,qy,qz,qw" as uploaded
};

class Catalog {
 public:
  explicit Catalog(storage::Database& db);

  void CreateSession(const SessionRow& row);
  std::optional<SessionRow> FindSession(const std::string& id);
  std::vector<SessionRow> ListSessions();
  void DeleteSession(const std::string& id);  // with its cameras, images and jobs

  void SetMap(const std::string& id, const std::string& format, int64_t points);
  void SetTrajectory(const std::string& id, bool has);
  void SetExtrinsic(const std::string& id, bool has);
  void StartRun(const std::string& id, int64_t run, const std::string& options);
  void SetResult(const std::string& id, RunResult result, const std::string& error,
                 int64_t colored);

  void PutCamera(const std::string& session, const CameraRow& camera);
  std::vector<CameraRow> ListCameras(const std::string& session);
  void PutImage(const std::string& session, const ImageRow& image);  // keeps seq on replace
  std::vector<ImageRow> ListImages(const std::string& session);      // by seq

 private:
  storage::Database& db_;
};

}  // namespace limner::service
