#include "service/session_store.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>

#include "engine/core/check.h"
#include "engine/io/atomic_file.h"
#include "engine/io/bundle.h"
#include "engine/io/camera_yaml.h"
#include "engine/io/las_writer.h"
#include "engine/io/ply_io.h"
#include "engine/io/point_reader.h"
#include "engine/io/pose_io.h"
#include "engine/pipeline/pipeline.h"
#include "engine/pipeline/report.h"
#include "service/coloring_run.h"
#include "service/data_layout.h"
#include "service/store_colorizer.h"
#include "storage/candidate_spill.h"
#include "storage/errors.h"
#include "storage/store_nearest.h"
#include "storage/tile_cache.h"
#include "storage/tile_store.h"
#include "storage/viewer/tile_server.h"

namespace limner::service {
// The service layer is built on the tile store's types.
using namespace storage;  // NOLINT(build/namespaces)

namespace fs = std::filesystem;
using nlohmann::json;

// A session's tile store opened for jobs and queries, with its tile cache.
// The store is opened with one run's engine options; a job of another run
// reopens it.
struct SessionData {
  std::mutex mutex;                          // guards opening below
  std::shared_ptr<StoreColorizer> coloring;  // shared: a reopen never pulls it from a user
  int64_t run = -1;                          // whose options `coloring` was opened with
  std::atomic<size_t> bytes{0};
  uint64_t last_used = 0;
};

namespace {

double Now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

std::string RandomHex(size_t n) {
  static std::mutex mutex;
  static std::mt19937_64 rng{std::random_device{}()};
  std::lock_guard<std::mutex> lock(mutex);
  std::string s;
  for (size_t i = 0; i < n; ++i) s += "0123456789abcdef"[rng() % 16];
  return s;
}

std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  LIMNER_CHECK(in.good(), path << ": cannot open");
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void ReplaceAll(std::string* s, const std::string& from, const std::string& to) {
  if (from.empty()) return;
  for (size_t pos = 0; (pos = s->find(from, pos)) != std::string::npos; pos += to.size())
    s->replace(pos, from.size(), to);
}

// Engine errors name the file they read; clients know it by its upload name.
[[noreturn]] void Rethrow(const Error& e, const std::string& path, const std::string& shown) {
  std::string message = e.what();
  ReplaceAll(&message, path, shown);
  throw Error(message);
}

void RemoveQuietly(const std::string& path) {
  std::error_code ec;
  fs::remove(path, ec);
}

void Rename(const std::string& from, const std::string& to) {
  std::error_code ec;
  fs::rename(from, to, ec);
  if (ec) throw InternalError("rename " + from + " -> " + to + ": " + ec.message());
}

json PoseExact(const Rigid3d& p) {
  return {{"q", {p.rotation.x(), p.rotation.y(), p.rotation.z(), p.rotation.w()}},
          {"t", {p.translation.x(), p.translation.y(), p.translation.z()}}};
}

Rigid3d PoseFromExact(const json& j) {
  const auto q = j.at("q").get<std::vector<double>>();
  const auto t = j.at("t").get<std::vector<double>>();
  Rigid3d p;
  p.rotation = Eigen::Quaterniond(q[3], q[0], q[1], q[2]);
  p.translation = Eigen::Vector3d(t[0], t[1], t[2]);
  return p;
}

struct Manifest {
  std::vector<BundleImage> images;
  bool refine = true;
  std::string merge = "reliability";
};

Manifest ReadManifest(const std::string& path) {
  const json j = json::parse(ReadText(path));
  Manifest m;
  m.refine = j.at("refine").get<bool>();
  m.merge = j.at("merge").get<std::string>();
  for (const json& im : j.at("images")) {
    BundleImage b;
    b.name = im.at("name").get<std::string>();
    b.path = im.at("path").get<std::string>();
    b.camera = im.at("camera").get<std::string>();
    b.timestamp = im.at("timestamp").get<double>();
    b.world_from_camera_coarse = PoseFromExact(im.at("pose"));
    m.images.push_back(std::move(b));
  }
  return m;
}

ColorizeOptions EngineOptions(const Manifest& m, int threads) {
  ColorizeOptions o;
  o.refine = m.refine;
  o.merge = ParseMergeMode(m.merge);
  o.threads = threads;
  return o;
}

std::map<std::string, Camera> LoadCameras(const std::string& dir) {
  std::map<std::string, Camera> cameras;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return cameras;
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().extension() != ".yaml") continue;
    const std::string name = e.path().stem().string();
    cameras.emplace(name, ReadCameraYaml(e.path().string(), name));
  }
  return cameras;
}

// The coloring run of one run directory: the manifest's images with the
// session's cameras as they are now.
ColoringRun OpenRun(StoreColorizer* colorizer, const std::string& run_dir,
                    const std::string& session_dir, std::vector<BundleImage> images) {
  return ColoringRun(colorizer, run_dir, std::move(images),
                     LoadCameras(SessionLayout(session_dir).cameras_dir()));
}

std::string MapFile(const std::string& dir, const std::string& format) {
  return SessionLayout(dir).map(format);
}

}  // namespace

SessionStore::SessionStore(const StoreOptions& options) : options_(options) {
  LIMNER_CHECK(!options_.data_dir.empty(), "--data: a data directory is required");
  std::error_code ec;
  fs::create_directories(fs::path(options_.data_dir) / "sessions", ec);
  LIMNER_CHECK(!ec, options_.data_dir << ": cannot create data directory: " << ec.message());
  // One daemon per data dir: two would run the same jobs. The lock goes
  // with the process, so kill -9 leaves nothing to clean up.
  lock_fd_ =
      ::open(DataLayout(options_.data_dir).lock().c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  LIMNER_CHECK(lock_fd_ >= 0, options_.data_dir << ": cannot create limnerd.lock");
  LIMNER_CHECK(::flock(lock_fd_, LOCK_EX | LOCK_NB) == 0,
               options_.data_dir << ": another limnerd is using this data directory");
  db_ = std::make_unique<Database>(DataLayout(options_.data_dir).catalog());
  queue_ = std::make_unique<JobQueue>(*db_);
  catalog_ = std::make_unique<Catalog>(*db_);
  const int64_t requeued = queue_->RequeueRunning();
  if (requeued > 0)
    Log("requeued " + std::to_string(requeued) + " jobs left running by a previous run");
  const size_t removed = RemoveInterruptedWrites();
  if (removed > 0) Log("removed " + std::to_string(removed) + " files left by an interrupted run");
}

SessionStore::~SessionStore() {
  StopWorkers();
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

// Only this daemon writes under the data dir (limnerd.lock), and nothing is
// being written at start: an upload body (uploads/*.part) or a temporary of
// an atomic write (NAME.tmp.XXXXXX: spills, reports, exports) that exists
// now belongs to a run that was killed. Each can be up to a map's size.
size_t SessionStore::RemoveInterruptedWrites() {
  size_t removed = 0;
  std::error_code ec;
  const DataLayout data(options_.data_dir);
  for (const auto& session : fs::directory_iterator(data.sessions_dir(), ec)) {
    const SessionLayout paths(session.path().string());
    std::vector<fs::path> stale;
    for (const auto& e : fs::directory_iterator(paths.uploads_dir(), ec))
      if (e.path().extension() == ".part") stale.push_back(e.path());
    for (const auto& run : fs::directory_iterator(paths.runs_dir(), ec))
      for (const auto& e : fs::directory_iterator(run.path(), ec))
        if (e.path().filename().string().find(".tmp.") != std::string::npos)
          stale.push_back(e.path());
    for (const fs::path& p : stale) removed += fs::remove(p, ec);
  }
  return removed;
}

void SessionStore::Log(const std::string& line) const {
  if (options_.log) options_.log(line);
}

void SessionStore::StartWorkers() {
  stop_ = false;
  for (int i = 0; i < std::max(1, options_.threads); ++i)
    workers_.emplace_back([this] { WorkerLoop(); });
}

void SessionStore::StopWorkers() {
  stop_ = true;
  if (queue_) queue_->Wake();
  for (auto& t : workers_) t.join();
  workers_.clear();
}

void SessionStore::WorkerLoop() {
  while (!stop_) {
    std::optional<JobRow> job;
    try {
      job = queue_->Claim(500);
    } catch (const std::exception& e) {
      Log(std::string("job queue: ") + e.what());
      std::this_thread::sleep_for(std::chrono::milliseconds(500));
      continue;
    }
    if (!job) continue;
    const auto t0 = std::chrono::steady_clock::now();
    std::string error;
    try {
      if (job->kind == JobKind::kMerge)
        RunMergeJob(*job);
      else
        RunImageJob(*job);
    } catch (const Error& e) {
      error = UserMessage(e.what());
    } catch (const std::exception& e) {
      Log("job " + std::to_string(job->id) + " internal error: " + e.what());
      error = "internal error";
    }
    // Messages name files inside the session directory; clients know them
    // by their upload names.
    ReplaceAll(&error, SessionDir(job->session) + "/", "");
    try {
      queue_->Finish(job->id, error);
      if (job->kind == JobKind::kMerge && !error.empty())
        catalog_->SetResult(job->session, RunResult::kFailed, error, 0);
    } catch (const std::exception& e) {
      Log(std::string("job queue: ") + e.what());
    }
    const double ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    char line[512];
    std::snprintf(line, sizeof(line), "job %lld session=%s kind=%s image=%s state=%s ms=%.0f%s%s",
                  static_cast<long long>(job->id), job->session.c_str(), JobKindName(job->kind),
                  job->image.c_str(), error.empty() ? "done" : "failed", ms,
                  error.empty() ? "" : " error=", error.substr(0, 300).c_str());
    Log(line);
  }
}

std::shared_ptr<SessionData> SessionStore::Data(const std::string& sid) {
  std::shared_ptr<SessionData> data;
  {
    std::lock_guard<std::mutex> lock(cache_mutex_);
    auto& slot = cache_[sid];
    if (!slot) slot = std::make_shared<SessionData>();
    slot->last_used = ++cache_clock_;
    data = slot;
    // Evict least recently used sessions over the budget; users of an evicted
    // entry keep it alive through their shared_ptr.
    size_t total = 0;
    for (const auto& [id, d] : cache_) total += d->bytes;
    while (total > options_.cache_mb * 1024 * 1024 && cache_.size() > 1) {
      auto oldest = cache_.end();
      for (auto it = cache_.begin(); it != cache_.end(); ++it)
        if (it->second != data &&
            (oldest == cache_.end() || it->second->last_used < oldest->second->last_used))
          oldest = it;
      if (oldest == cache_.end()) break;
      total -= oldest->second->bytes;
      cache_.erase(oldest);
    }
  }
  return data;
}

void SessionStore::DropData(const std::string& sid) {
  std::lock_guard<std::mutex> lock(cache_mutex_);
  cache_.erase(sid);
}

bool SessionStore::ValidFileName(const std::string& name) {
  if (name.empty() || name.size() > 200 || name[0] == '.') return false;
  for (char c : name)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-'))
      return false;
  return true;
}

SessionLayout SessionStore::Paths(const std::string& sid) const {
  return DataLayout(options_.data_dir).session(sid);
}

std::string SessionStore::SessionDir(const std::string& sid) const {
  return DataLayout(options_.data_dir).session(sid).dir();
}

std::string SessionStore::RunDir(const std::string& sid, int64_t run) const {
  return Paths(sid).run(run).dir();
}

std::string SessionStore::TileStoreDir(const std::string& sid) {
  RequireSession(sid);
  return Paths(sid).store();
}

std::string SessionStore::ImageFilePath(const std::string& sid, const std::string& filename) {
  RequireSession(sid);
  for (const ImageRow& image : catalog_->ListImages(sid))
    if (image.filename == filename) return Paths(sid).image(filename);
  throw NotFound("image '" + filename + "' not found in session '" + sid + "'");
}

SessionRow SessionStore::RequireSession(const std::string& sid) {
  std::optional<SessionRow> row = catalog_->FindSession(sid);
  if (!row) throw NotFound("session '" + sid + "' not found");
  return *row;
}

void SessionStore::RequireIdle(const std::string& sid) {
  if (queue_->Busy(sid))
    throw Conflict("session '" + sid + "' is processing: wait for its jobs to finish");
}

std::unique_lock<std::mutex> SessionStore::LockSessionWrites(const std::string& sid,
                                                             const std::string& what) {
  std::shared_ptr<std::mutex> m;
  {
    std::lock_guard<std::mutex> lock(write_locks_mutex_);
    std::shared_ptr<std::mutex>& slot = write_locks_[sid];
    if (!slot) slot = std::make_shared<std::mutex>();
    m = slot;
  }
  std::unique_lock<std::mutex> lock(*m, std::try_to_lock);
  if (!lock.owns_lock())
    throw Conflict("session '" + sid + "' is busy installing a map or starting a run: retry " +
                   what + " when it is done");
  return lock;
}

std::string SessionStore::SessionJsonFromRow(const SessionRow& row) {
  const JobCounts c = queue_->Count(row.id);
  const std::vector<CameraRow> cameras = catalog_->ListCameras(row.id);
  json cams = json::array();
  for (const CameraRow& cam : cameras)
    cams.push_back({{"name", cam.name}, {"width", cam.width}, {"height", cam.height}});
  std::string state = "empty";
  if (!row.map_format.empty()) state = "ready";
  if (row.result == RunResult::kDone) state = "done";
  if (row.result == RunResult::kFailed) state = "failed";
  if (c.queued + c.running > 0) state = "processing";
  json j = {
      {"id", row.id},
      {"name", row.name},
      {"created", row.created},
      {"state", state},
      {"map", row.map_format.empty() ? json(nullptr)
                                     : json{{"format", row.map_format}, {"points", row.points}}},
      {"points", row.points},
      {"cameras", cams},
      {"images", catalog_->ListImages(row.id).size()},
      {"has_trajectory", row.has_trajectory},
      {"has_extrinsic", row.has_extrinsic},
      {"run", row.run},
      {"jobs",
       {{"queued", c.queued},
        {"running", c.running},
        {"done", c.done},
        {"failed", c.failed},
        {"total", c.total()}}},
      {"progress", c.total() ? double(c.done + c.failed) / c.total() : 0.0},
      {"colored", row.colored}};
  if (!row.result_error.empty()) j["error"] = row.result_error;
  return j.dump();
}

std::string SessionStore::CreateSession(const std::string& name) {
  SessionRow row;
  row.id = RandomHex(16);
  row.name = name;
  row.created = Now();
  std::error_code ec;
  fs::create_directories(Paths(row.id).uploads_dir(), ec);
  if (ec) throw InternalError(SessionDir(row.id) + ": " + ec.message());
  catalog_->CreateSession(row);
  return SessionJsonFromRow(RequireSession(row.id));
}

std::string SessionStore::SessionJson(const std::string& sid) {
  return SessionJsonFromRow(RequireSession(sid));
}

std::string SessionStore::ListSessionsJson() {
  json list = json::array();
  for (const SessionRow& row : catalog_->ListSessions())
    list.push_back(json::parse(SessionJsonFromRow(row)));
  return json{{"sessions", list}}.dump();
}

std::vector<std::pair<std::string, std::string>> SessionStore::SessionNames() {
  std::vector<std::pair<std::string, std::string>> out;
  for (const SessionRow& row : catalog_->ListSessions()) out.emplace_back(row.id, row.name);
  return out;
}

void SessionStore::DeleteSession(const std::string& sid) {
  RequireSession(sid);
  // Not under a map install: its ingest would re-create the deleted folder.
  std::unique_lock<std::mutex> lock = LockSessionWrites(sid, "the delete");
  // Jobs go with the catalog rows in one transaction: a worker still running
  // one of them finds its row gone and its output directory removed.
  catalog_->DeleteSession(sid);
  DropData(sid);
  lock.unlock();
  {
    std::lock_guard<std::mutex> locks(write_locks_mutex_);
    write_locks_.erase(sid);
  }
  std::error_code ec;
  fs::remove_all(SessionDir(sid), ec);
  if (ec) Log("delete " + sid + ": " + ec.message());
}

std::string SessionStore::NewUploadPath(const std::string& sid) {
  RequireSession(sid);
  RequireIdle(sid);
  std::error_code ec;
  fs::create_directories(Paths(sid).uploads_dir(), ec);
  return Paths(sid).uploads_dir() + "/" + RandomHex(12) + ".part";
}

std::string SessionStore::InstallMap(const std::string& sid, const std::string& upload,
                                     const std::string& format_name) {
  RequireSession(sid);
  const std::unique_lock<std::mutex> lock = LockSessionWrites(sid, "the map upload");
  RequireIdle(sid);
  const std::string shown = "map." + format_name;
  const std::string dir = SessionDir(sid);
  ParseMapFormat(format_name);
  // The upload is validated by ingesting it into the session's tile store:
  // the same streaming readers, so a map of any size is checked in bounded
  // memory. The previous map stays aside until the new one is in.
  const std::string map_path = MapFile(dir, format_name);
  const std::string kept = SessionLayout(dir).map_previous();
  std::string previous;
  for (const char* f : {"ply", "pcd", "las"}) {
    if (fs::exists(MapFile(dir, f))) {
      previous = f;
      Rename(MapFile(dir, f), kept);
    }
  }
  DropData(sid);
  PrepareStoreResult prepared;
  try {
    Rename(upload, map_path);
    PrepareStoreOptions prepare;
    prepare.threads = options_.threads;
    prepare.cache_mb = SessionCacheMb();
    prepare.estimate_normals = false;  // the first job's: uploads stay I/O-bound
    prepared = PrepareColoringStore(map_path, TileStoreDir(sid),
                                    EngineOptions({}, options_.threads), prepare);
    LIMNER_CHECK(prepared.points > 0, map_path << ": the map holds no points");
  } catch (const Error& e) {
    RemoveQuietly(map_path);
    RemoveQuietly(upload);
    if (!previous.empty()) Rename(kept, MapFile(dir, previous));
    // The store now holds the rejected map (incomplete): the next job
    // re-ingests the kept one.
    Rethrow(e, map_path, shown);
  }
  RemoveQuietly(kept);
  catalog_->SetMap(sid, format_name, static_cast<int64_t>(prepared.points));
  const TileStore store(TileStoreDir(sid));
  return json{{"format", format_name},
              {"points", prepared.points},
              {"has_intensity", store.has_intensity()}}
      .dump();
}

std::string SessionStore::InstallCamera(const std::string& sid, const std::string& name,
                                        const std::string& upload) {
  RequireSession(sid);
  const std::string shown = "cameras/" + name + ".yaml";
  Camera camera;
  try {
    if (!ValidFileName(name) || name.find('.') != std::string::npos)
      LIMNER_THROW("camera name '" << name << "' must use only letters, digits, '_' and '-'");
    camera = ParseCameraYaml(ReadText(upload), shown, name);
  } catch (const Error& e) {
    RemoveQuietly(upload);
    Rethrow(e, upload, shown);
  }
  std::error_code ec;
  fs::create_directories(Paths(sid).cameras_dir(), ec);
  Rename(upload, SessionDir(sid) + "/" + shown);
  catalog_->PutCamera(sid, {name, camera.width, camera.height});
  return json{{"name", name}, {"width", camera.width}, {"height", camera.height}}.dump();
}

std::string SessionStore::InstallTrajectory(const std::string& sid, const std::string& upload) {
  RequireSession(sid);
  size_t poses = 0;
  try {
    poses = ParseTrajectory(ReadText(upload), "trajectory.txt").size();
    LIMNER_CHECK(poses > 0, "trajectory.txt: holds no poses");
  } catch (const Error& e) {
    RemoveQuietly(upload);
    Rethrow(e, upload, "trajectory.txt");
  }
  Rename(upload, Paths(sid).trajectory());
  catalog_->SetTrajectory(sid, true);
  return json{{"poses", poses}}.dump();
}

std::string SessionStore::InstallExtrinsic(const std::string& sid, const std::string& upload) {
  RequireSession(sid);
  Rigid3d pose;
  try {
    pose = ParseExtrinsicYaml(ReadText(upload), "extrinsic.yaml");
  } catch (const Error& e) {
    RemoveQuietly(upload);
    Rethrow(e, upload, "extrinsic.yaml");
  }
  Rename(upload, Paths(sid).extrinsic());
  catalog_->SetExtrinsic(sid, true);
  const auto m = pose.ToRowMajor();
  return json{{"T_sensor_camera", std::vector<double>(m.begin(), m.end())}}.dump();
}

std::string SessionStore::InstallImage(const std::string& sid, const std::string& filename,
                                       const std::string& upload, const std::string& camera_name,
                                       const std::string& timestamp, const std::string& pose) {
  RequireSession(sid);
  const std::string shown = "images/" + filename;
  ImageRow row;
  row.filename = filename;
  row.camera = camera_name;
  int width = 0, height = 0;
  std::optional<CameraRow> camera;  // the camera it will be processed with, when known
  try {
    LIMNER_CHECK(ValidFileName(filename),
                 "image file name '" << filename
                                     << "' must be a plain file name (letters, digits, '.', '_', "
                                        "'-'; no path, no leading dot)");
    LIMNER_CHECK(!pose.empty() || !timestamp.empty(),
                 shown << ": give its coarse pose (pose=tx,ty,tz,qx,qy,qz,qw) or its timestamp "
                          "(timestamp=) for the trajectory");
    if (!pose.empty()) {
      // The same parser as image_poses.txt, so a pose given here is the
      // pose the offline CLI reads from the same numbers.
      std::string line = pose;
      std::replace(line.begin(), line.end(), ',', ' ');
      ParseImagePoses("image " + line + "\n", "pose");
      row.pose = pose;
    }
    if (!timestamp.empty()) {
      const auto stamps = ParseImageStamps(timestamp + " image\n", "timestamp");
      row.has_timestamp = true;
      row.timestamp = stamps.at(0).timestamp;
    }
    const std::vector<CameraRow> cameras = catalog_->ListCameras(sid);
    if (!camera_name.empty()) {
      for (const CameraRow& c : cameras)
        if (c.name == camera_name) camera = c;
      LIMNER_CHECK(camera, shown << ": unknown camera '" << camera_name
                                 << "' (upload it first: PUT cameras/" << camera_name << ")");
    } else if (cameras.size() == 1) {
      camera = cameras.front();
    }
    if (camera) {
      const Camera cam = ReadCameraYaml(Paths(sid).camera(camera->name), camera->name);
      CheckImageFile(upload, &cam);
    } else {
      CheckImageFile(upload, nullptr);  // checked against its camera when processed
    }
    (void)width;
    (void)height;
  } catch (const Error& e) {
    RemoveQuietly(upload);
    std::string message = e.what();
    ReplaceAll(&message, upload, shown);
    ReplaceAll(&message, SessionDir(sid) + "/", "");
    throw Error(message);
  }
  RequireIdle(sid);
  std::error_code ec;
  fs::create_directories(Paths(sid).images_dir(), ec);
  Rename(upload, SessionDir(sid) + "/" + shown);
  catalog_->PutImage(sid, row);
  return json{{"filename", filename}, {"camera", camera ? camera->name : camera_name}}.dump();
}

std::string SessionStore::StartProcessing(const std::string& sid, bool refine,
                                          const std::string& merge) {
  RequireSession(sid);
  const std::unique_lock<std::mutex> lock = LockSessionWrites(sid, "process");
  const SessionRow row = RequireSession(sid);  // after the lock: a map install may have set it
  RequireIdle(sid);
  ParseMergeMode(merge);
  const std::string dir = SessionDir(sid);
  LIMNER_CHECK(!row.map_format.empty(), "session has no map: PUT map first");
  const std::vector<ImageRow> images = catalog_->ListImages(sid);
  LIMNER_CHECK(!images.empty(), "session has no images: PUT images first");
  const std::map<std::string, Camera> cameras = LoadCameras(SessionLayout(dir).cameras_dir());
  LIMNER_CHECK(!cameras.empty(), "session has no camera: PUT cameras/{name} first");
  LIMNER_CHECK(images.size() < 65535, "at most 65534 images per session");

  // Poses as LoadBundle computes them: from the pose parameter through the
  // image_poses.txt parser, or by interpolating the trajectory.
  bool all_posed = true;
  for (const ImageRow& im : images) all_posed = all_posed && !im.pose.empty();
  std::vector<BundleImage> entries;
  if (all_posed) {
    std::string text;
    for (const ImageRow& im : images) {
      std::string p = im.pose;
      std::replace(p.begin(), p.end(), ',', ' ');
      text += im.filename + " " + p + "\n";
    }
    const std::vector<NamedPose> poses = ParseImagePoses(text, "pose");
    for (size_t i = 0; i < images.size(); ++i) {
      BundleImage b;
      b.name = images[i].filename;
      b.path = SessionLayout(dir).image(images[i].filename);
      b.world_from_camera_coarse = poses[i].pose;
      b.timestamp = images[i].timestamp;
      b.camera = images[i].camera;
      entries.push_back(std::move(b));
    }
  } else {
    // Named: the image without a pose that sends every image through the
    // trajectory, and the image that then lacks the timestamp it needs.
    const auto unposed = std::find_if(images.begin(), images.end(),
                                      [](const ImageRow& im) { return im.pose.empty(); });
    for (const ImageRow& im : images)
      LIMNER_CHECK(
          im.has_timestamp,
          "image '" << im.filename << "' has "
                    << (im.pose.empty() ? "neither pose nor timestamp" : "a pose but no timestamp")
                    << ", and image '" << unposed->filename
                    << "' has no pose: give every image pose=, or every image "
                       "timestamp= (with the trajectory and the extrinsic)");
    LIMNER_CHECK(row.has_trajectory && row.has_extrinsic,
                 "images without pose= need the trajectory and the extrinsic: PUT trajectory "
                 "and PUT extrinsic first");
    const std::vector<StampedPose> trajectory = ReadTrajectory(SessionLayout(dir).trajectory());
    const Rigid3d sensor_from_camera = ReadExtrinsicYaml(SessionLayout(dir).extrinsic());
    // Bundle loading allows this much extrapolation past the trajectory's ends.
    constexpr double kMaxExtrapolationS = 0.1;
    for (const ImageRow& im : images) {
      BundleImage b;
      b.name = im.filename;
      b.path = SessionLayout(dir).image(im.filename);
      b.timestamp = im.timestamp;
      b.camera = im.camera;
      try {
        b.world_from_camera_coarse =
            InterpolateTrajectory(trajectory, im.timestamp, kMaxExtrapolationS) *
            sensor_from_camera;
      } catch (const Error& e) {
        LIMNER_THROW("image '" << im.filename << "': " << e.what() << " (trajectory.txt)");
      }
      entries.push_back(std::move(b));
    }
  }
  for (BundleImage& b : entries) {
    if (b.camera.empty()) {
      LIMNER_CHECK(cameras.size() == 1, "image '" << b.name
                                                  << "' names no camera, and the session has "
                                                  << cameras.size() << " cameras");
      b.camera = cameras.begin()->first;
    }
    LIMNER_CHECK(cameras.count(b.camera),
                 "image '" << b.name << "' names unknown camera '" << b.camera << "'");
  }

  const int64_t run = row.run + 1;
  const std::string run_dir = RunDir(sid, run);
  std::error_code ec;
  fs::remove_all(run_dir, ec);
  fs::create_directories(run_dir, ec);
  if (ec) throw InternalError(run_dir + ": " + ec.message());
  json manifest = {{"refine", refine}, {"merge", merge}, {"images", json::array()}};
  std::vector<std::string> names;
  for (const BundleImage& b : entries) {
    manifest["images"].push_back({{"name", b.name},
                                  {"path", b.path},
                                  {"camera", b.camera},
                                  {"timestamp", b.timestamp},
                                  {"pose", PoseExact(b.world_from_camera_coarse)}});
    names.push_back(b.name);
  }
  WriteFileAtomically(RunLayout(run_dir).manifest(), manifest.dump());
  const std::string options = json{{"refine", refine}, {"merge", merge}}.dump();
  catalog_->StartRun(sid, run, options);
  queue_->EnqueueRun(sid, run, names);
  return json{
      {"id", sid}, {"run", run}, {"jobs", names.size() + 1}, {"refine", refine}, {"merge", merge}}
      .dump();
}

void SessionStore::RunImageJob(const JobRow& job) {
  const Manifest m = ReadManifest(Paths(job.session).run(job.run).manifest());
  LIMNER_CHECK(job.image_index >= 0 && static_cast<size_t>(job.image_index) < m.images.size(),
               "job names image " << job.image_index << " of " << m.images.size());
  std::shared_ptr<SessionData> data = Data(job.session);
  const std::shared_ptr<StoreColorizer> colorizer = OpenStore(job.session, job.run, data.get());
  queue_->SetProgress(job.id, 0.1);  // store open: the scene, alignment and coloring follow
  OpenRun(colorizer.get(), RunDir(job.session, job.run), SessionDir(job.session), m.images)
      .RunImage(job.image_index);
  queue_->SetProgress(job.id, 0.9);
}

std::shared_ptr<StoreColorizer> SessionStore::OpenStore(const std::string& sid, int64_t run,
                                                        SessionData* data) {
  std::lock_guard<std::mutex> lock(data->mutex);
  if (data->coloring && (run < 0 || data->run == run)) return data->coloring;
  const SessionRow row = RequireSession(sid);
  if (row.map_format.empty()) throw Conflict("session '" + sid + "' has no map yet");
  if (run < 0) run = row.run;
  Manifest m;
  const std::string manifest = Paths(sid).run(run).manifest();
  std::error_code ec;
  if (fs::is_regular_file(manifest, ec)) m = ReadManifest(manifest);
  const ColorizeOptions options = EngineOptions(m, options_.threads);
  // Normally a no-op (the upload prepared the store); after a crash during
  // an upload or a rejected upload it re-ingests the kept map.
  PrepareStoreOptions prepare;
  prepare.threads = options_.threads;
  prepare.cache_mb = SessionCacheMb();
  const PrepareStoreResult prepared = PrepareColoringStore(MapFile(SessionDir(sid), row.map_format),
                                                           TileStoreDir(sid), options, prepare);
  data->coloring.reset();  // its cache's memory goes before the new one's
  data->coloring = std::make_shared<StoreColorizer>(TileStoreDir(sid), options, SessionCacheMb());
  data->coloring->set_normals_ms(prepared.normals_seconds * 1e3);
  data->run = run;
  data->bytes = SessionCacheMb() << 20;
  return data->coloring;
}

size_t SessionStore::SessionCacheMb() const {
  // Two sessions open at once (two job workers) share the budget.
  return std::max<size_t>(16, options_.cache_mb / 2);
}

void SessionStore::RunMergeJob(const JobRow& job) {
  const std::string run_dir = RunDir(job.session, job.run);
  const Manifest m = ReadManifest(RunLayout(run_dir).manifest());
  std::map<int64_t, JobRow> image_jobs;
  for (const JobRow& j : queue_->List(job.session))
    if (j.kind == JobKind::kImage && j.run == job.run) image_jobs[j.image_index] = j;
  std::shared_ptr<SessionData> data = Data(job.session);
  const std::shared_ptr<StoreColorizer> colorizer = OpenStore(job.session, job.run, data.get());
  ColoringRun run = OpenRun(colorizer.get(), run_dir, SessionDir(job.session), m.images);
  std::vector<ImageResult> images(m.images.size());
  for (size_t i = 0; i < m.images.size(); ++i) {
    auto it = image_jobs.find(static_cast<int64_t>(i));
    if (it == image_jobs.end()) throw InternalError("merge: no job for image " + std::to_string(i));
    std::optional<ImageResult> spilled;
    if (it->second.state != JobState::kFailed) spilled = run.SpilledImage(i);
    if (it->second.state != JobState::kFailed && !spilled)
      throw InternalError("merge: image " + std::to_string(i) + " has no result");
    images[i] = spilled ? std::move(*spilled) : FailedImageResult(m.images[i], it->second.error);
  }
  queue_->SetProgress(job.id, 0.2);
  const RunSummary summary = run.Finish(
      &images, {RunLayout(run_dir).colored("ply"), RunLayout(run_dir).report()}, options_.threads,
      [&](const JointStepSummary&) { queue_->SetProgress(job.id, 0.4); });
  queue_->SetProgress(job.id, 0.9);
  BuildNodeFiles(TileStoreDir(job.session));  // viewers' coarse nodes: no tile reads per request
  catalog_->SetResult(job.session, RunResult::kDone, "",
                      static_cast<int64_t>(summary.coloring.colored));
  // Earlier runs' outputs are superseded now; keeping them would grow the
  // data dir by a map's candidates per re-process.
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(Paths(job.session).runs_dir(), ec)) {
    const std::string name = e.path().filename().string();
    if (name.find_first_not_of("0123456789") == std::string::npos && std::stoll(name) < job.run)
      fs::remove_all(e.path(), ec);
  }
}

std::string SessionStore::JobsJson(const std::string& sid) {
  RequireSession(sid);
  json jobs = json::array();
  for (const JobRow& j : queue_->List(sid)) {
    json o = {{"id", j.id},
              {"kind", JobKindName(j.kind)},
              {"state", JobStateName(j.state)},
              {"progress", j.progress},
              {"run", j.run},
              {"attempts", j.attempts},
              {"created", j.created},
              {"started", j.started},
              {"finished", j.finished}};
    if (j.kind == JobKind::kImage) {
      o["image"] = j.image;
      o["image_index"] = j.image_index;
    }
    o["error"] = j.error.empty() ? json(nullptr) : json(j.error);
    jobs.push_back(std::move(o));
  }
  return json{{"jobs", jobs}}.dump();
}

std::string SessionStore::ImagesJson(const std::string& sid) {
  const SessionRow row = RequireSession(sid);
  const std::string report = Paths(sid).run(row.run).report();
  std::error_code ec;
  if (row.result == RunResult::kDone && fs::is_regular_file(report, ec)) return ReadText(report);
  // Not merged yet: the uploaded images with their job states.
  std::map<std::string, std::string> states;
  for (const JobRow& j : queue_->List(sid))
    if (j.kind == JobKind::kImage) states[j.image] = JobStateName(j.state);
  json images = json::array();
  for (const ImageRow& im : catalog_->ListImages(sid)) {
    json o = {
        {"name", im.filename}, {"camera", im.camera}, {"status", "coarse"}, {"points_colored", 0}};
    if (states.count(im.filename)) o["job_state"] = states[im.filename];
    images.push_back(std::move(o));
  }
  return json{{"images", images}, {"points", row.points}, {"colored", 0}, {"final", false}}.dump();
}

std::string SessionStore::ExportPath(const std::string& sid, const std::string& format) {
  const SessionRow row = RequireSession(sid);
  const std::string colored = Paths(sid).run(row.run).colored("ply");
  std::error_code ec;
  if (row.result != RunResult::kDone || !fs::is_regular_file(colored, ec))
    throw Conflict("session '" + sid + "' has no colored map yet: POST process and wait");
  if (format == "ply") return colored;
  // The first exports of a format convert once: the others wait for it.
  const std::lock_guard<std::mutex> converting(export_mutex_);
  if (format == "pcd") {
    const std::string pcd = Paths(sid).run(row.run).colored("pcd");
    if (fs::is_regular_file(pcd, ec)) return pcd;
    AtomicFile file(pcd);
    std::ofstream& out = file.stream();
    const uint64_t n = PlyVertexCount(colored);
    out << "# .PCD v0.7 - written by limnerd\nVERSION 0.7\n"
        << "FIELDS x y z rgb source_index image_id score\nSIZE 8 8 8 4 4 4 4\n"
        << "TYPE F F F U U I F\nCOUNT 1 1 1 1 1 1 1\nWIDTH " << n << "\nHEIGHT 1\n"
        << "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS " << n << "\nDATA binary\n";
    // In chunks: exports of maps larger than memory.
    ReadColoredPlyChunks(colored, size_t{1} << 18, [&](const ColoredCloud& cloud) {
      for (size_t i = 0; i < cloud.size(); ++i) {
        const uint32_t rgb = (uint32_t{cloud.rgb[i][0]} << 16) | (uint32_t{cloud.rgb[i][1]} << 8) |
                             uint32_t{cloud.rgb[i][2]};
        out.write(reinterpret_cast<const char*>(cloud.positions[i].data()), 24);
        out.write(reinterpret_cast<const char*>(&rgb), 4);
        out.write(reinterpret_cast<const char*>(&cloud.source_index[i]), 4);
        out.write(reinterpret_cast<const char*>(&cloud.image_id[i]), 4);
        out.write(reinterpret_cast<const char*>(&cloud.score[i]), 4);
      }
    });
    file.Commit();
    return pcd;
  }
  if (format == "las") {
    const std::string las = Paths(sid).run(row.run).colored("las");
    if (!fs::is_regular_file(las, ec)) ConvertColoredPlyToLas(colored, las);
    return las;
  }
  LIMNER_THROW("export format '" << format << "' is not supported (use ply, pcd or las)");
}

std::string SessionStore::ProvenanceJson(const std::string& sid, uint64_t index) {
  const SessionRow row = RequireSession(sid);
  const std::string run_dir = RunDir(sid, row.run);
  std::error_code ec;
  if (row.result != RunResult::kDone || !fs::is_regular_file(RunLayout(run_dir).report(), ec))
    throw Conflict("session '" + sid + "' has no colored map yet: POST process and wait");
  std::shared_ptr<SessionData> data = Data(sid);
  const std::shared_ptr<StoreColorizer> session = OpenStore(sid, -1, data.get());
  const StoreColorizer& coloring = *session;
  const uint64_t num_points = coloring.points();
  if (index >= num_points)
    throw NotFound("point " + std::to_string(index) + " not found: the map has " +
                   std::to_string(num_points) + " points (source_index 0.." +
                   std::to_string(num_points - 1) + ")");
  const Provenance p = coloring.Lookup(static_cast<uint32_t>(index));

  const json report = json::parse(ReadText(RunLayout(run_dir).report()));
  const json& images = report.at("images");
  json list = json::array();
  for (const Candidate& c : p.candidates) {
    const json& im = images.at(c.image);
    const float gain = im.value("exposure_gain", 1.0f);
    const Rgb compensated = CompensatedColor(c, gain);
    list.push_back({{"image_id", c.image},
                    {"image", im.at("name")},
                    {"pixel", {c.u, c.v}},
                    {"color", {c.rgb[0], c.rgb[1], c.rgb[2]}},
                    {"color_compensated", {compensated[0], compensated[1], compensated[2]}},
                    {"exposure_gain", gain},
                    {"incidence_deg", c.incidence_deg},
                    {"range_m", c.range_m},
                    {"reprojection_error_px", c.reprojection_px},
                    {"score", c.score},
                    {"at_depth_edge", (c.flags & kCandidateAtDepthEdge) != 0},
                    {"near_border", (c.flags & kCandidateNearBorder) != 0},
                    {"chosen", static_cast<int32_t>(c.image) == p.chosen_image}});
  }
  return json{{"source_index", index},
              {"position", {p.position.x(), p.position.y(), p.position.z()}},
              {"rgb", {p.rgb[0], p.rgb[1], p.rgb[2]}},
              {"image_id", p.chosen_image},
              {"image", p.chosen_image >= 0 ? images.at(p.chosen_image).at("name") : json(nullptr)},
              {"score", p.score},
              {"merge", report.value("merge", "")},
              {"candidates", list}}
      .dump();
}

std::string SessionStore::NearestJson(const std::string& sid, double x, double y, double z) {
  const SessionRow row = RequireSession(sid);
  if (row.map_format.empty()) throw Conflict("session '" + sid + "' has no map yet");
  std::shared_ptr<SessionData> data = Data(sid);
  const std::shared_ptr<StoreColorizer> session = OpenStore(sid, -1, data.get());
  const StoreColorizer& coloring = *session;
  const NearestPoint n = FindNearestPoint(coloring.store(), coloring.cache(), {x, y, z});
  return json{{"source_index", n.source_index},
              {"position", {n.position.x(), n.position.y(), n.position.z()}},
              {"distance", n.distance}}
      .dump();
}

JobCounts SessionStore::AllJobCounts() { return queue_->Count(""); }

SessionStore::CacheTotals SessionStore::TileCacheTotals() {
  CacheTotals total;
  std::lock_guard<std::mutex> lock(cache_mutex_);
  for (const auto& [sid, data] : cache_) {
    std::shared_ptr<StoreColorizer> coloring;
    {
      std::lock_guard<std::mutex> data_lock(data->mutex);
      coloring = data->coloring;
    }
    if (!coloring) continue;
    const TileCacheStats s = coloring->cache()->stats();
    total.hits += s.hits, total.misses += s.misses, total.evictions += s.evictions;
    total.bytes += s.bytes, total.capacity_bytes += s.capacity_bytes;
  }
  return total;
}

int64_t SessionStore::PointsColored() {
  int64_t n = 0;
  for (const SessionRow& row : catalog_->ListSessions()) n += row.colored;
  return n;
}

}  // namespace limner::service
