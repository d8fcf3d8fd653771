// The store's own SQLite catalog (DIR/tiles.sqlite): a key/value meta table
// (schema_version, ingest state and parameters), the tile table and the LOD
// node table. Separate from the daemon's session catalog so the tile store
// can be opened, rebuilt or deleted on its own.
#pragma once

#include <memory>
#include <string>

#include "storage/sqlite_db.h"

namespace limner::storage {

std::string CatalogPath(const std::string& dir);

// Opens (creating the schema when missing); throws when the file's
// schema_version is not the one this code writes.
std::unique_ptr<Database> OpenTileCatalog(const std::string& dir);

// Empty string when absent.
std::string GetMeta(Database& db, const std::string& key);
void SetMeta(Database& db, const std::string& key, const std::string& value);

}  // namespace limner::storage
