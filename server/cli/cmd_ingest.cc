// limner ingest MAP --data DIR [--tile-size M] [--buffer-mb N] [--cache-mb M]
//   [--normals] [--no-lod] [--threads N]
// Builds the out-of-core tile store of a map and prints one JSON object of
// figures (points, tiles, rates, cache counters) on stdout.
#include <sys/resource.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>

#include "server/cli/commands.h"
#include "storage/ingest.h"
#include "storage/tile_cache.h"
#include "storage/tile_normals.h"
#include "storage/tile_store.h"

namespace limner::cli {

void AddIngestCommand(CLI::App& app) {
  auto map = std::make_shared<std::string>();
  auto data = std::make_shared<std::string>();
  auto o = std::make_shared<storage::IngestOptions>();
  auto cache_mb = std::make_shared<size_t>(512);
  auto normals = std::make_shared<bool>(false);
  auto no_lod = std::make_shared<bool>(false);
  auto quiet = std::make_shared<bool>(false);
  CLI::App* cmd = app.add_subcommand("ingest", "build the out-of-core tile store of a map");
  cmd->add_option("map", *map, "map file (.ply, .pcd, .las)")->required();
  cmd->add_option("--data", *data, "store directory (replaced)")->required();
  cmd->add_option("--tile-size", o->tile_size_m, "tile edge in metres");
  cmd->add_option("--max-tile-points", o->max_tile_points,
                  "split denser tiles into 2^3 or 4^3 nested ones (0: never)");
  cmd->add_option("--buffer-mb", o->buffer_mb, "buffered points before spilling to disk");
  cmd->add_option("--voxel-size", o->voxel_size_m, "spatial index voxel edge in metres");
  cmd->add_option("--cache-mb", *cache_mb, "tile cache bound for the normals stage");
  cmd->add_option("--threads", o->threads, "worker threads (default: all cores)");
  cmd->add_flag("--normals", *normals, "also estimate per-tile normals (with halo)");
  cmd->add_flag("--no-lod", *no_lod, "skip the level-of-detail octree");
  cmd->add_flag("--quiet", *quiet, "no progress on stderr");
  cmd->callback([=] {
    storage::IngestOptions options = *o;
    options.build_lod = !*no_lod;
    options.progress = !*quiet;
    const storage::IngestResult r = storage::IngestMap(*map, *data, options);
    nlohmann::json j = {{"points", r.points},
                        {"tiles", r.tiles},
                        {"lod_nodes", r.lod_nodes},
                        {"max_tile_points", r.max_tile_points},
                        {"tile_size_m", r.tile_size_m},
                        {"split_level", r.split_level},
                        {"restarted_incomplete", r.restarted_incomplete},
                        {"spilled_mb", r.spilled_bytes / 1048576.0},
                        {"read_seconds", r.read_seconds},
                        {"finalize_seconds", r.finalize_seconds},
                        {"ingest_seconds", r.seconds},
                        {"ingest_mpts_per_s", r.points / 1e6 / std::max(1e-9, r.seconds)}};
    if (*normals) {
      storage::TileStore store(*data);
      storage::TileCache cache(store, storage::TileCache::MegabytesToBytes(*cache_mb));
      storage::TileNormalOptions no;
      no.normals.threads = o->threads;
      const storage::TileNormalResult n = storage::EstimateTileNormals(store, &cache, no);
      const storage::TileCacheStats s = cache.stats();
      j["normals_seconds"] = n.seconds;
      j["normals_mpts_per_s"] = r.points / 1e6 / std::max(1e-9, n.seconds);
      j["halo_points"] = n.halo_points;
      j["cache"] = {{"hits", s.hits},
                    {"misses", s.misses},
                    {"evictions", s.evictions},
                    {"capacity_mb", *cache_mb}};
    }
    rusage ru{};
    getrusage(RUSAGE_SELF, &ru);
    j["peak_rss_mb"] = ru.ru_maxrss / 1024.0;
    std::printf("%s\n", j.dump().c_str());
  });
}

}  // namespace limner::cli
