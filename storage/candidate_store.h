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

#include "engine/candidate.h"
#include "engine/core/point_cloud.h"
#include "engine/merge.h"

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

  // All zero / -1 for a tile nothing has colored yet.
  MergedTileColors ReadMerged(uint32_t tile) const;
  Provenance Lookup(uint32_t source_index) const;
  // The images that have a block in this tile, ascending.
  std::vector<uint16_t> ImagesOf(uint32_t tile) const;

 private:
  void MergeTile(uint32_t tile, const CandidateMergeOptions& merge) const;
  const TileStore& store_;
  TileCache* cache_;
};

}  // namespace limner::storage
