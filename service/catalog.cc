#include "service/catalog.h"

#include "storage/errors.h"

namespace limner::service {
// The service layer is built on the tile store's types.
using namespace storage;  // NOLINT(build/namespaces)
namespace {

SessionRow ReadSession(Statement& s) {
  SessionRow r;
  r.id = s.ColumnText(0);
  r.name = s.ColumnText(1);
  r.created = s.ColumnDouble(2);
  r.map_format = s.ColumnText(3);
  r.points = s.ColumnInt(4);
  r.has_trajectory = s.ColumnInt(5) != 0;
  r.has_extrinsic = s.ColumnInt(6) != 0;
  r.run = s.ColumnInt(7);
  r.options = s.ColumnText(8);
  r.result = ParseRunResult(s.ColumnText(9));
  r.result_error = s.ColumnText(10);
  r.colored = s.ColumnInt(11);
  return r;
}

constexpr const char* kSessionColumns =
    "id, name, created, map_format, points, has_trajectory, has_extrinsic, run, options, result, "
    "result_error, colored";

}  // namespace

const char* RunResultName(RunResult result) {
  switch (result) {
    case RunResult::kDone:
      return "done";
    case RunResult::kFailed:
      return "failed";
    case RunResult::kNone:
      break;
  }
  return "none";
}

RunResult ParseRunResult(const std::string& name) {
  for (RunResult r : {RunResult::kNone, RunResult::kDone, RunResult::kFailed})
    if (name == RunResultName(r)) return r;
  throw InternalError("sessions table: unknown result '" + name + "'");
}

Catalog::Catalog(Database& db) : db_(db) {
  Transaction t(db_);
  db_.Execute(R"(
    CREATE TABLE IF NOT EXISTS sessions (
      id TEXT PRIMARY KEY, name TEXT NOT NULL, created REAL NOT NULL,
      map_format TEXT NOT NULL DEFAULT '', points INTEGER NOT NULL DEFAULT 0,
      has_trajectory INTEGER NOT NULL DEFAULT 0, has_extrinsic INTEGER NOT NULL DEFAULT 0,
      run INTEGER NOT NULL DEFAULT 0, options TEXT NOT NULL DEFAULT '',
      result TEXT NOT NULL DEFAULT 'none', result_error TEXT NOT NULL DEFAULT '',
      colored INTEGER NOT NULL DEFAULT 0);
    CREATE TABLE IF NOT EXISTS cameras (
      session TEXT NOT NULL, name TEXT NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL,
      PRIMARY KEY (session, name));
    CREATE TABLE IF NOT EXISTS images (
      session TEXT NOT NULL, seq INTEGER NOT NULL, filename TEXT NOT NULL,
      camera TEXT NOT NULL DEFAULT '', has_timestamp INTEGER NOT NULL DEFAULT 0,
      timestamp REAL NOT NULL DEFAULT 0, pose TEXT NOT NULL DEFAULT '',
      PRIMARY KEY (session, filename));
  )");
  t.Commit();
}

void Catalog::CreateSession(const SessionRow& row) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, "INSERT INTO sessions (id, name, created) VALUES (?, ?, ?)");
  s.Bind(1, row.id).Bind(2, row.name).Bind(3, row.created).Run();
}

std::optional<SessionRow> Catalog::FindSession(const std::string& id) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE id = ?");
  s.Bind(1, id);
  if (!s.Step()) return std::nullopt;
  return ReadSession(s);
}

std::vector<SessionRow> Catalog::ListSessions() {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_,
              std::string("SELECT ") + kSessionColumns + " FROM sessions ORDER BY created, id");
  std::vector<SessionRow> out;
  while (s.Step()) out.push_back(ReadSession(s));
  return out;
}

void Catalog::DeleteSession(const std::string& id) {
  Transaction t(db_);
  for (const char* sql :
       {"DELETE FROM jobs WHERE session = ?", "DELETE FROM images WHERE session = ?",
        "DELETE FROM cameras WHERE session = ?", "DELETE FROM sessions WHERE id = ?"}) {
    Statement s(db_, sql);
    s.Bind(1, id).Run();
  }
  t.Commit();
}

void Catalog::SetMap(const std::string& id, const std::string& format, int64_t points) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, "UPDATE sessions SET map_format = ?, points = ?, result = 'none' WHERE id = ?");
  s.Bind(1, format).Bind(2, points).Bind(3, id).Run();
}

void Catalog::SetTrajectory(const std::string& id, bool has) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, "UPDATE sessions SET has_trajectory = ? WHERE id = ?");
  s.Bind(1, int64_t{has}).Bind(2, id).Run();
}

void Catalog::SetExtrinsic(const std::string& id, bool has) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, "UPDATE sessions SET has_extrinsic = ? WHERE id = ?");
  s.Bind(1, int64_t{has}).Bind(2, id).Run();
}

void Catalog::StartRun(const std::string& id, int64_t run, const std::string& options) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_,
              "UPDATE sessions SET run = ?, options = ?, result = 'none', result_error = '', "
              "colored = 0 WHERE id = ?");
  s.Bind(1, run).Bind(2, options).Bind(3, id).Run();
}

void Catalog::SetResult(const std::string& id, RunResult result, const std::string& error,
                        int64_t colored) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, "UPDATE sessions SET result = ?, result_error = ?, colored = ? WHERE id = ?");
  s.Bind(1, std::string(RunResultName(result))).Bind(2, error).Bind(3, colored).Bind(4, id).Run();
}

void Catalog::PutCamera(const std::string& session, const CameraRow& camera) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_,
              "INSERT INTO cameras (session, name, width, height) VALUES (?, ?, ?, ?) "
              "ON CONFLICT (session, name) DO UPDATE SET width = excluded.width, "
              "height = excluded.height");
  s.Bind(1, session)
      .Bind(2, camera.name)
      .Bind(3, int64_t{camera.width})
      .Bind(4, int64_t{camera.height});
  s.Run();
}

std::vector<CameraRow> Catalog::ListCameras(const std::string& session) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_, "SELECT name, width, height FROM cameras WHERE session = ? ORDER BY name");
  s.Bind(1, session);
  std::vector<CameraRow> out;
  while (s.Step())
    out.push_back(
        {s.ColumnText(0), static_cast<int>(s.ColumnInt(1)), static_cast<int>(s.ColumnInt(2))});
  return out;
}

void Catalog::PutImage(const std::string& session, const ImageRow& image) {
  Transaction t(db_);
  Statement s(db_,
              "INSERT INTO images (session, seq, filename, camera, has_timestamp, timestamp, pose) "
              "VALUES (?1, (SELECT COALESCE(MAX(seq), -1) + 1 FROM images WHERE session = ?1), "
              "?2, ?3, ?4, ?5, ?6) ON CONFLICT (session, filename) DO UPDATE SET "
              "camera = excluded.camera, has_timestamp = excluded.has_timestamp, "
              "timestamp = excluded.timestamp, pose = excluded.pose");
  s.Bind(1, session).Bind(2, image.filename).Bind(3, image.camera);
  s.Bind(4, int64_t{image.has_timestamp}).Bind(5, image.timestamp).Bind(6, image.pose);
  s.Run();
  t.Commit();
}

std::vector<ImageRow> Catalog::ListImages(const std::string& session) {
  std::lock_guard<std::recursive_mutex> lock(db_.mutex());
  Statement s(db_,
              "SELECT seq, filename, camera, has_timestamp, timestamp, pose FROM images "
              "WHERE session = ? ORDER BY seq");
  s.Bind(1, session);
  std::vector<ImageRow> out;
  while (s.Step()) {
    ImageRow r;
    r.seq = s.ColumnInt(0);
    r.filename = s.ColumnText(1);
    r.camera = s.ColumnText(2);
    r.has_timestamp = s.ColumnInt(3) != 0;
    r.timestamp = s.ColumnDouble(4);
    r.pose = s.ColumnText(5);
    out.push_back(std::move(r));
  }
  return out;
}

}  // namespace limner::service
