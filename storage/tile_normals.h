// Normals and point spacing per tile, estimated on the tile plus a halo of
// points from its 26 neighbours, so points at a tile's edge get the same
// neighbourhood as in the whole map (the k-NN search never sees the seam).
// A separate stage from ingest (timed on its own); results go to
// DIR/normals/<id>.bin.
#pragma once

#include <cstdint>
#include <string>

#include "engine/color/surface_geometry.h"

namespace limner::storage {

class TileStore;
class TileCache;

struct TileNormalOptions {
  NormalOptions normals;
  // Neighbour points within this distance of a tile's bounds join its fit;
  // it must exceed the k-th neighbour distance for seam-free results.
  double halo_m = 1.0;
  void Validate() const;
};

struct TileNormalResult {
  size_t tiles = 0;
  uint64_t points = 0;
  uint64_t halo_points = 0;
  double seconds = 0;
  // Summed over the worker threads: where the time goes.
  double gather_seconds = 0;  // reading tiles, copying the halo
  double fit_seconds = 0;     // kd-tree builds, k-NN queries, plane fits
  double write_seconds = 0;
};

// Reads tiles through the cache (each tile is also a neighbour of 26 others).
// Tiles run in parallel (options.normals.threads), each on one thread.
// Resumable: tiles whose normals file is already there (and verifies) for
// the same options are kept; files of other options are discarded first.
// DIR/normals/complete records the options once every tile has its file.
TileNormalResult EstimateTileNormals(const TileStore& store, TileCache* cache,
                                     const TileNormalOptions& options);

// Whether every tile has normals for these options (neighbours, halo).
bool TileNormalsComplete(const TileStore& store, const TileNormalOptions& options);

// The tile as the per-image stages consume it: positions relative to the
// tile origin, normals and spacing from EstimateTileNormals.
SurfaceGeometry ReadTileGeometry(const TileStore& store, TileCache* cache, uint32_t tile_id);
// The same into *g and through *buffer, reusing their memory: a scene cut
// from hundreds of tiles would otherwise fault in fresh pages for every one.
void ReadTileGeometry(const TileStore& store, TileCache* cache, uint32_t tile_id,
                      SurfaceGeometry* g, std::string* buffer);

}  // namespace limner::storage
