// The daemon's sessions on disk (service/data_layout.h), in memory and in
// the catalog.
// Sessions are processed through the tile store, the same code path as
// `limner colorize`; memory is bounded by the tile caches (--cache-mb),
// not by the maps.
// Results and JSON answers are strings so callers need no JSON library.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "service/catalog.h"
#include "service/data_layout.h"
#include "service/job_queue.h"
#include "storage/sqlite_db.h"

namespace limner::service {

struct StoreOptions {
  std::string data_dir;
  size_t cache_mb = 2048;
  int threads = 2;  // job workers; normals and scoring use this many too
  std::function<void(const std::string&)> log;  // one line per event
};

struct SessionData;  // the opened tile store (session_store.cc)
class StoreColorizer;

class SessionStore {
 public:
  explicit SessionStore(const StoreOptions& options);
  ~SessionStore();  // stops the workers

  void StartWorkers();
  void StopWorkers();

  // Sessions. JSON objects as in api/openapi.yaml. Unknown ids throw NotFound.
  std::string CreateSession(const std::string& name);
  std::string SessionJson(const std::string& sid);
  std::string ListSessionsJson();
  void DeleteSession(const std::string& sid);
  std::vector<std::pair<std::string, std::string>> SessionNames();  // (id, name)

  // Uploads: the caller streams the body to NewUploadPath() (the session must
  // exist and not be processing), then hands the file to one Install*, which
  // validates it with the engine's readers and renames it into place, or
  // throws limner::Error naming the problem and removes it.
  std::string NewUploadPath(const std::string& sid);
  std::string InstallMap(const std::string& sid, const std::string& upload,
                         const std::string& format);
  std::string InstallCamera(const std::string& sid, const std::string& name,
                            const std::string& upload);
  std::string InstallTrajectory(const std::string& sid, const std::string& upload);
  std::string InstallExtrinsic(const std::string& sid, const std::string& upload);
  // camera, timestamp, pose: the query parameters as given ("" = absent).
  std::string InstallImage(const std::string& sid, const std::string& filename,
                           const std::string& upload, const std::string& camera,
                           const std::string& timestamp, const std::string& pose);

  // Processing: one image job per image plus the merge job.
  std::string StartProcessing(const std::string& sid, bool refine, const std::string& merge);
  std::string JobsJson(const std::string& sid);

  // Results of the last finished run.
  std::string ImagesJson(const std::string& sid);
  // The file to stream for format ply|pcd (written on first request).
  std::string ExportPath(const std::string& sid, const std::string& format);
  std::string ProvenanceJson(const std::string& sid, uint64_t source_index);
  std::string NearestJson(const std::string& sid, double x, double y, double z);

  // The session's tile store directory (DATA/sessions/SID/store): tiles,
  // LOD, candidates and merged colors once its map has been processed. The
  // directory may not exist yet. Unknown sessions throw NotFound.
  std::string TileStoreDir(const std::string& sid);
  // The stored file of an uploaded image, by its upload name. Unknown
  // sessions or images throw NotFound.
  std::string ImageFilePath(const std::string& sid, const std::string& filename);

  // For /metrics.
  JobCounts AllJobCounts();
  // Tile caches of the sessions open now (hits and misses since they opened).
  // Its own struct: this header stays free of Eigen, which the HTTP layer
  // must not include after httplib (resolv.h's `_res` macro breaks it).
  struct CacheTotals {
    uint64_t hits = 0, misses = 0, evictions = 0;
    size_t bytes = 0, capacity_bytes = 0;
  };
  CacheTotals TileCacheTotals();
  int64_t PointsColored();

  // Plain file names and camera names: no separators, no leading dot.
  static bool ValidFileName(const std::string& name);

 private:
  SessionRow RequireSession(const std::string& sid);
  void RequireIdle(const std::string& sid);
  // Map installs and process starts of one session, one at a time: they
  // move the map aside and number runs, so a second one while the first is
  // under way is refused (Conflict naming `what`) rather than interleaved.
  std::unique_lock<std::mutex> LockSessionWrites(const std::string& sid, const std::string& what);
  SessionLayout Paths(const std::string& sid) const;
  std::string SessionDir(const std::string& sid) const;
  std::string RunDir(const std::string& sid, int64_t run) const;
  std::shared_ptr<SessionData> Data(const std::string& sid);
  void DropData(const std::string& sid);
  // The session's tile store opened with run `run`'s options (-1: any run,
  // the last run's options if it must be opened), prepared if needed.
  std::shared_ptr<StoreColorizer> OpenStore(const std::string& sid, int64_t run, SessionData* data);
  size_t SessionCacheMb() const;
  void WorkerLoop();
  // At start: removes what writes interrupted by a kill left behind; returns
  // how many files.
  size_t RemoveInterruptedWrites();
  void RunImageJob(const JobRow& job);
  void RunMergeJob(const JobRow& job);
  std::string SessionJsonFromRow(const SessionRow& row);
  void Log(const std::string& line) const;

  StoreOptions options_;
  std::unique_ptr<storage::Database> db_;
  std::unique_ptr<Catalog> catalog_;
  std::unique_ptr<JobQueue> queue_;
  std::mutex cache_mutex_;
  std::mutex export_mutex_;       // held while an export format is converted
  std::mutex write_locks_mutex_;  // guards write_locks_
  std::map<std::string, std::shared_ptr<std::mutex>> write_locks_;
  std::map<std::string, std::shared_ptr<SessionData>> cache_;
  uint64_t cache_clock_ = 0;
  std::atomic<bool> stop_{false};
  std::vector<std::thread> workers_;
  int lock_fd_ = -1;
};

}  // namespace limner::service
