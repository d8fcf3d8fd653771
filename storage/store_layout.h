// Where a tile store keeps what: the one place that spells its on-disk
// layout (docs/tile_store.md describes each part). Everything that reads or
// writes a store's files takes the path from here.
//
//   DIR/tiles.sqlite         the store's catalog (tiles, LOD nodes, meta)
//   DIR/tiles/N.vdb          one file per tile (named in the catalog)
//   DIR/point_tiles.bin      the tile of every source point, in source order
//   DIR/index.vdb            the occupancy grid of the spatial index
//   DIR/spill/N.spill        per-tile spills while an ingest runs
//   DIR/lod/refs.bin         the LOD nodes' point references
//   DIR/normals/N.bin        per-tile normals; params, complete
//   DIR/candidates/T/I.blk   image I's color candidates in tile T
//   DIR/colors/T.bin         tile T's merged colors; state.bin
//   DIR/nodes/               encoded viewer nodes (a cache); gray.txt
//   DIR/source.fingerprint   the map file the store was ingested from
//   DIR/runs/                coloring runs' spills (service/coloring_run.h)
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

namespace limner::storage {

class StoreLayout {
 public:
  explicit StoreLayout(std::string dir) : dir_(std::move(dir)) {}

  const std::string& dir() const { return dir_; }
  std::string catalog() const { return dir_ + "/tiles.sqlite"; }
  std::string tiles_dir() const { return dir_ + "/tiles"; }
  // A tile's file as the catalog names it ("tiles/N.vdb").
  std::string tile_file(const std::string& name) const { return dir_ + "/" + name; }
  std::string point_tiles() const { return dir_ + "/point_tiles.bin"; }
  std::string index() const { return dir_ + "/index.vdb"; }
  std::string spill_dir() const { return dir_ + "/spill"; }
  std::string ingest_spill(size_t slot) const {
    return spill_dir() + "/" + std::to_string(slot) + ".spill";
  }
  std::string lod_dir() const { return dir_ + "/lod"; }
  std::string lod_refs() const { return lod_dir() + "/refs.bin"; }
  std::string normals_dir() const { return dir_ + "/normals"; }
  std::string normals(uint32_t tile) const {
    return normals_dir() + "/" + std::to_string(tile) + ".bin";
  }
  std::string normals_params() const { return normals_dir() + "/params"; }
  std::string normals_complete() const { return normals_dir() + "/complete"; }
  std::string candidates_dir() const { return dir_ + "/candidates"; }
  std::string candidate_dir(uint32_t tile) const {
    return candidates_dir() + "/" + std::to_string(tile);
  }
  std::string candidate_block(uint32_t tile, uint32_t image) const {
    return candidate_dir(tile) + "/" + std::to_string(image) + ".blk";
  }
  std::string colors_dir() const { return dir_ + "/colors"; }
  std::string colors(uint32_t tile) const {
    return colors_dir() + "/" + std::to_string(tile) + ".bin";
  }
  std::string colors_state() const { return colors_dir() + "/state.bin"; }
  std::string nodes_dir() const { return dir_ + "/nodes"; }
  std::string gray_nodes() const { return nodes_dir() + "/gray.txt"; }
  std::string fingerprint() const { return dir_ + "/source.fingerprint"; }
  std::string runs_dir() const { return dir_ + "/runs"; }

 private:
  std::string dir_;
};

}  // namespace limner::storage
