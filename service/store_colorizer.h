// Coloring a map through the out-of-core tile store: the one code path of
// `limner colorize` and of the daemon's jobs.
//
//   PrepareColoringStore(map, dir)     ingest (unless dir already holds a
//                                      complete store of that map), then the
//                                      tile normals that are missing
//   StoreColorizer session(dir, ...)  opens the store with a tile cache
//   session.RunImage(i) on any thread  frustum query -> those tiles through
//                                      the cache -> Scene -> the engine's
//                                      per-image stage (RunImageJob)
//   session.Finish(images, load)       normalizers, scores, exposure gains,
//                                      candidate blocks, merge (streamed: one
//                                      image's candidates in memory at a time)
//   session.WriteColoredPly(path)      colored.ply from the merged tiles
//
// Between RunImage and Finish the caller keeps each image's unscored
// candidates, e.g. in a spill file (candidate_spill.h), and hands Finish a
// loader. Memory is bounded by the tile cache, the scenes of the running
// jobs and one image's candidates; nothing is sized by the whole map.
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <shared_mutex>
#include <string>
#include <vector>

#include "engine/io/bundle.h"
#include "engine/pipeline/pipeline.h"
#include "storage/candidate_store.h"
#include "storage/ingest.h"
#include "storage/tile_normals.h"

namespace limner::storage {
class TileStore;
class TileCache;
class SpatialIndex;
}  // namespace limner::storage

namespace limner::service {

struct PrepareStoreOptions {
  storage::IngestOptions ingest;  // tile size, buffers, threads, LOD
  // Normals: neighbors from ColorizeOptions::normals are copied in by
  // PrepareColoringStore; halo_m as here.
  storage::TileNormalOptions normals;
  size_t cache_mb = 512;                        // tile cache of the normals stage
  int threads = 0;                              // normals stage; 0 = all cores
  bool progress = false;                        // "colorize: ..." lines on stderr
  std::function<void(const std::string&)> log;  // if set, receives the progress lines instead
  // false: ingest only (the daemon validates an upload that way and leaves
  // the normals to the session's first job).
  bool estimate_normals = true;
};

struct PrepareStoreResult {
  bool ingested = false;    // false: the store already held this map
  bool restarted = false;   // an interrupted ingest was found and redone
  size_t normal_tiles = 0;  // tiles whose normals were computed now
  uint64_t points = 0;
  double ingest_seconds = 0;
  double normals_seconds = 0;
};

// Makes store_dir a complete store of map_path with normals for `normals`
// (neighbours from colorize.normals). Idempotent: a complete store of the
// same map (path, size, modification time, recorded after the ingest
// committed) is kept, and only tiles without normals are computed. Crash-
// safe and resumable: an interrupted ingest restarts, interrupted normals go
// on where they stopped. A re-ingest removes store_dir/runs (spilled jobs of
// the old map). Throws limner::Error naming the map on bad input.
PrepareStoreResult PrepareColoringStore(const std::string& map_path, const std::string& store_dir,
                                        const ColorizeOptions& colorize,
                                        const PrepareStoreOptions& options);

// What Finish computed, for report.json (see ToReportResult).
struct ColoringSummary {
  ScoreNormalizers normalizers;
  MergeMode merge = MergeMode::kReliability;
  std::vector<float> gains;  // per image
  uint64_t points = 0;
  uint64_t colored = 0;
  double normals_ms = 0;  // copied from StoreColorizer::normals_ms()
  double images_ms = 0;   // sum of the images' time_ms
  double merge_ms = 0;    // Finish's wall time
  double joint_ms = 0;    // the joint stage's, set by the caller that ran it
};

// Streams image i's unscored candidates, in the order RunImage returned
// them, to `consume` in chunks of at most max_chunk (the consumer may modify
// a chunk). Finish holds one chunk at a time, not a huge image's list.
using CandidateConsumer = std::function<void(CandidateList* chunk)>;
using CandidateLoader =
    std::function<void(size_t image, size_t max_chunk, const CandidateConsumer& consume)>;
// Image i's candidates from the spill file path_of(i) (candidate_spill.h).
CandidateLoader SpillFileLoader(std::function<std::string(size_t image)> path_of);
// Image i's candidates from (*lists)[i], which must outlive the loader.
CandidateLoader InMemoryLoader(const std::vector<CandidateList>* lists);

class StoreColorizer {
 public:
  // store_dir must hold a complete store with normals (PrepareColoringStore).
  // cache_mb bounds the decoded tiles the cache retains.
  StoreColorizer(const std::string& store_dir, const ColorizeOptions& options, size_t cache_mb);
  ~StoreColorizer();
  StoreColorizer(const StoreColorizer&) = delete;
  StoreColorizer& operator=(const StoreColorizer&) = delete;

  uint64_t points() const;
  const ColorizeOptions& options() const { return options_; }
  const storage::TileStore& store() const { return *store_; }
  storage::TileCache* cache() const { return cache_.get(); }
  storage::CandidateStore& candidate_store() const { return *candidates_; }
  // Shown as the report's normals time (e.g. PrepareStoreResult's).
  void set_normals_ms(double ms) { normals_ms_ = ms; }
  // Candidates Finish loads at once (36 bytes each, plus about as much for
  // grouping them into blocks); the result does not depend on it.
  void set_finish_chunk(size_t candidates) { finish_chunk_ = std::max<size_t>(1, candidates); }

  // One image job: the engine's RunImageJob on scenes cut from the store
  // (QueryFrustum with SceneOptions' range and margin, then only those tiles).
  // Thread-safe: jobs of several workers may run at once. Throws
  // limner::Error like RunImageJob (undecodable image, size mismatch).
  ImageResult RunImage(const BundleImage& image, const Camera& camera, size_t index,
                       CandidateList* candidates) const;
  // The same job streaming its candidates to `sink` as each image strip is
  // colored (e.g. CandidateSpillWriter::sink()), so a job holds one strip's
  // candidates, not a fifth of a huge map's.
  ImageResult RunImage(const BundleImage& image, const Camera& camera, size_t index,
                       const CandidateSink& sink) const;

  // The job again at result.world_from_camera, coloring only (the joint
  // stage moved the image; engine RecolorImageJob).
  ImageResult RecolorImage(const BundleImage& image, const Camera& camera, size_t index,
                           const ImageResult& result, const CandidateSink& sink) const;

  // After every image's job (failed ones: FailedImageResult, no candidates;
  // load is not called for images with candidates == 0). Replaces whatever
  // candidates and merged colors the store held: normalizers over all
  // candidates (same subsampling as ComputeNormalizers), scores, exposure
  // gains (EstimateExposureGains' rule, grouped per tile), one candidate
  // block per (tile, image), merge in options.merge. Fills each image's
  // exposure_gain and points_colored. Not thread-safe with RunImage.
  ColoringSummary Finish(std::vector<ImageResult>* images, const CandidateLoader& load);

  // colored.ply exactly as WriteColoredPly(ToColoredCloud(...)) writes it
  // (same header and fields, points in source_index order), streamed per
  // tile into a preallocated temporary file, then renamed. After Finish.
  void WriteColoredPly(const std::string& path) const;

  // Every candidate of one point and the chosen one (after Finish).
  storage::Provenance Lookup(uint32_t source_index) const;

 private:
  // job(scenes) on the store's scenes, holding huge_job_mutex_ exclusively
  // when the image's scene at world_from_camera exceeds max_scene_points;
  // freed memory returned after.
  template <typename Job>
  ImageResult RunBounded(const Camera& camera, const Rigid3d& world_from_camera,
                         const Job& job) const;

  ColorizeOptions options_;
  std::unique_ptr<storage::TileStore> store_;
  std::unique_ptr<storage::SpatialIndex> index_;
  std::unique_ptr<storage::TileCache> cache_;
  std::unique_ptr<storage::CandidateStore> candidates_;
  Eigen::Vector3d origin_ = Eigen::Vector3d::Zero();  // the scenes' origin, as in memory
  double normals_ms_ = 0;
  // Jobs whose scene exceeds options.max_scene_points hold it exclusively:
  // two of them at once would each bring a huge scene's working set on top
  // of the cache; ordinary jobs share it and run in parallel.
  mutable std::shared_mutex huge_job_mutex_;
  size_t finish_chunk_ = size_t{8} << 20;
};

// The ColorizeResult that engine/report.h's WriteReport / ReportToJson take
// (images, points, colored, merge, normalizers, timings; no per-point data).
ColorizeResult ToReportResult(const std::vector<ImageResult>& images,
                              const ColoringSummary& summary);

}  // namespace limner::service
