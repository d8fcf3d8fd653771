// Color candidates kept per (tile, image) block, and the merged color of
// every point kept per tile, so that
//   - an image job that finishes updates only the tiles it saw (its block is
//     written, those tiles are re-merged from their blocks),
//   - a re-merge in another mode reads the stored candidates: no image is
//     projected again,
//   - the provenance of one point (all its candidates) is a binary search in
//     each of its tile's blocks.
// Layout: DIR/candidates/<tile>/<image>.blk, DIR/colors/<tile>.bin, each
// written atomically (temporary, fsync, rename).
//
// Blocks store 26 bytes per candidate instead of the engine's 36: the point
// is the index within the tile (the source_index comes from the tile), the
// image and its pose's reprojection error are per block, and the incidence
// angle is kept in hundredths of a degree (the score, computed from the
// exact angle, is stored exactly).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "engine/color/candidate.h"
#include "engine/color/merge.h"
#include "engine/core/point_cloud.h"

namespace limner::storage {

class TileStore;
class TileCache;

struct CandidateMergeOptions {
  MergeMode mode = MergeMode::kReliability;
  std::vector<float> gains;  // per image (exposure compensation); empty = none
  int threads = 0;           // for Remerge
};

struct AddImageResult {
  size_t candidates = 0;
  size_t tiles_touched = 0;
  double seconds = 0;
};

struct MergedTileColors {
  std::vector<Rgb> rgb;
  std::vector<int32_t> image_id;  // -1 = not colored
  std::vector<float> score;
  size_t size() const { return rgb.size(); }
};

struct Provenance {
  uint32_t source_index = 0;
  uint32_t tile = 0;
  uint32_t index = 0;  // within the tile
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  std::vector<Candidate> candidates;  // every image that saw the point, in image order
  int32_t chosen_image = -1;          // from the merged colors
  Rgb rgb{};
  float score = 0;
};

class CandidateStore {
 public:
  CandidateStore(const TileStore& store, TileCache* cache);

  // One finished image job. Candidates name points by source_index; a block
  // already stored for this image is replaced (a re-run of the job).
  AddImageResult AddImage(uint16_t image, const CandidateList& candidates,
                          const CandidateMergeOptions& merge);
  // Re-merges every tile that has candidates, in merge.mode.
  size_t Remerge(const CandidateMergeOptions& merge);

  // Writes the image's blocks without merging any tile (the session's
  // Finish merges once, after the exposure gains are known). Like AddImage,
  // replaces the image's earlier blocks.
  // append: the candidates continue the image's list (later points, e.g. the
  // next chunk of a spill file): they join its blocks instead of replacing
  // them, giving the blocks one call with the whole list would.
  AddImageResult WriteImageBlocks(uint16_t image, const CandidateList& candidates,
                                  bool append = false);
  // Removes every block and merged color (a new run starts from nothing).
  void Clear();
  // false: block and color files are renamed into place without an fsync
  // each (the caller syncs once, e.g. when the files can be rebuilt from
  // elsewhere until then). Default true.
  void set_sync_each_write(bool sync) { sync_each_write_ = sync; }

  // Records the gains and mode the stored merged colors were made with
  // (DIR/colors/state.bin), so ReadMerged(tile, mode) can re-merge one tile
  // in another mode. Remerge and AddImage call it.
  void WriteMergeState(const CandidateMergeOptions& merge);

  // All zero / -1 for a tile nothing has colored yet.
  MergedTileColors ReadMerged(uint32_t tile) const;
  // The tile's merged colors in `mode`: the stored ones when they were made
  // in that mode, otherwise merged now from the tile's blocks with the
  // recorded gains (nothing is projected again; nothing is written); also
  // during a Remerge (the state is removed until it ends). Thread-safe.
  MergedTileColors ReadMerged(uint32_t tile, MergeMode mode) const;
  // The tile's candidates of every image, as the engine's per-image lists
  // (index = image; points are tile indices, not source_index).
  std::vector<CandidateList> ReadTileCandidates(uint32_t tile) const;
  Provenance Lookup(uint32_t source_index) const;
  // The images that have a block in this tile, ascending.
  std::vector<uint16_t> ImagesOf(uint32_t tile) const;

 private:
  AddImageResult WriteBlocks(uint16_t image, const CandidateList& candidates, bool append,
                             std::vector<uint32_t>* touched);
  MergedColors MergeTileColors(uint32_t tile, const CandidateMergeOptions& merge) const;
  void MergeTile(uint32_t tile, const CandidateMergeOptions& merge) const;
  void WriteFile(const std::string& path, const std::string& content) const;
  const TileStore& store_;
  TileCache* cache_;
  bool sync_each_write_ = true;
};

}  // namespace limner::storage
