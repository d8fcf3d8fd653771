#include "storage/tile_catalog.h"

#include "engine/core/check.h"
#include "storage/store_layout.h"
#include "storage/tile_store.h"

namespace limner::storage {

std::string CatalogPath(const std::string& dir) { return StoreLayout(dir).catalog(); }

std::unique_ptr<Database> OpenTileCatalog(const std::string& dir) {
  auto db = std::make_unique<Database>(CatalogPath(dir));
  db->Execute(
      "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);"
      "CREATE TABLE IF NOT EXISTS tiles (id INTEGER PRIMARY KEY, kx INTEGER NOT NULL,"
      " ky INTEGER NOT NULL, kz INTEGER NOT NULL, ox REAL, oy REAL, oz REAL,"
      " min_x REAL, min_y REAL, min_z REAL, max_x REAL, max_y REAL, max_z REAL,"
      " point_count INTEGER NOT NULL, file TEXT NOT NULL, bytes INTEGER NOT NULL,"
      " UNIQUE (kx, ky, kz));"
      "CREATE TABLE IF NOT EXISTS lod_nodes (key TEXT PRIMARY KEY, depth INTEGER NOT NULL,"
      " x INTEGER NOT NULL, y INTEGER NOT NULL, z INTEGER NOT NULL,"
      " num_points INTEGER NOT NULL, byte_offset INTEGER NOT NULL);");
  const std::string version = GetMeta(*db, "schema_version");
  if (version.empty()) {
    SetMeta(*db, "schema_version", std::to_string(kTileStoreSchemaVersion));
  } else {
    LIMNER_CHECK(version == std::to_string(kTileStoreSchemaVersion),
                 CatalogPath(dir) << ": tile store schema version " << version
                                  << " is not supported (this build reads version "
                                  << kTileStoreSchemaVersion << "); re-ingest the map");
  }
  return db;
}

std::string GetMeta(Database& db, const std::string& key) {
  std::lock_guard<std::recursive_mutex> lock(db.mutex());
  Statement s(db, "SELECT value FROM meta WHERE key = ?1");
  s.Bind(1, key);
  std::string value;
  if (s.Step()) value = s.ColumnText(0);
  s.Reset();
  return value;
}

void SetMeta(Database& db, const std::string& key, const std::string& value) {
  std::lock_guard<std::recursive_mutex> lock(db.mutex());
  Statement s(db,
              "INSERT INTO meta (key, value) VALUES (?1, ?2)"
              " ON CONFLICT (key) DO UPDATE SET value = excluded.value");
  s.Bind(1, key).Bind(2, value).Run();
}

}  // namespace limner::storage
