// Streaming ingest of a PLY / PCD / LAS map of any size into a tile store
// (tile_store.h): chunks from the engine's PointReader are partitioned into
// per-tile buffers whose total is bounded by buffer_mb; the largest buffers
// spill to per-tile files when it is exceeded. After the read, each tile is
// assembled, written, sampled into the LOD octree and the spatial index.
//
// Crash safety: the catalog says "ingesting" until one final transaction
// records every tile and says "complete"; tile files are written as
// temporaries, made durable with one filesystem sync, then renamed. A store
// killed at any moment is therefore either complete or detectably
// incomplete; IngestMap on an incomplete store restarts from scratch.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "storage/lod.h"

namespace limner::storage {

struct IngestOptions {
  double tile_size_m = 16.0;
  // Tiles expected to hold more points are cut into 2 x 2 x 2 or 4 x 4 x 4
  // nested tiles (one finer grid for the whole map, see IngestResult's
  // tile_size_m), so a dense map's tiles stay small enough for the
  // normals, the cache and the image jobs. 0: never split.
  size_t max_tile_points = 1'000'000;
  size_t chunk_points = size_t{1} << 20;  // per ReadChunk call
  size_t buffer_mb = 64;                  // bound on buffered tile points before spilling
  double voxel_size_m = 1.0;              // spatial index occupancy resolution
  int threads = 0;                        // 0 = all cores
  bool build_lod = true;
  LodOptions lod;
  bool progress = false;  // progress lines on stderr
  void Validate() const;
};

struct IngestResult {
  uint64_t points = 0;
  size_t tiles = 0;
  size_t lod_nodes = 0;
  bool has_intensity = false;
  bool restarted_incomplete = false;  // an interrupted ingest was found and discarded
  uint64_t spilled_bytes = 0;
  size_t max_tile_points = 0;
  double tile_size_m = 0;  // of the stored tiles: options' tile_size_m / 2^split_level
  int split_level = 0;
  double read_seconds = 0;      // streaming read + partition (+ spills)
  double finalize_seconds = 0;  // tile files, LOD, index, sync, commit
  double tiles_seconds = 0;     //   of which: assembling + writing tiles, LOD, index
  double sync_seconds = 0;      //   of which: making them durable (sync, renames)
  double seconds = 0;
};

// Replaces whatever store_dir held. Throws limner::Error on bad input (with
// the reader's message); the store stays "ingesting" (incomplete) then.
IngestResult IngestMap(const std::string& map_path, const std::string& store_dir,
                       const IngestOptions& options);

}  // namespace limner::storage
