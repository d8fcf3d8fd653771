// The offline pipeline from a bundle to merged colors: normals, one scene
// job per image (extract, visibility, sample), scoring, exposure
// compensation, merge. The daemon runs the same stages through the store.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "engine/align/alignment.h"
#include "engine/align/joint_photometric.h"
#include "engine/color/candidate.h"
#include "engine/color/exposure.h"
#include "engine/color/image_colorizer.h"
#include "engine/color/merge.h"
#include "engine/color/scene.h"
#include "engine/color/scoring.h"
#include "engine/color/surface_geometry.h"
#include "engine/core/point_cloud.h"
#include "engine/io/bundle.h"

namespace limner {

struct ColorizeOptions {
  MergeMode merge = MergeMode::kReliability;
  bool refine = true;
  // The reprojection error assumed for an image whose pose was not refined:
  // the reprojection term of its candidates' scores.
  float prior_reprojection_px = 2.0f;
  // An image whose refinement was rejected keeps its coarse pose with this
  // reprojection error, so its colors lose wherever a refined image sees.
  float rejected_reprojection_px = 20.0f;
  // The scene the alignment sees extends this far past the image border, so
  // points that the true pose brings into view are there to match.
  double align_frustum_margin_px = 150.0;
  // Bounds a job's memory on huge maps: an alignment scene estimated above
  // this is thinned to about this many points (by a hash of the point id),
  // and a coloring scene above it is colored in horizontal strips of the
  // image (same candidates, up to float rounding). 0 = no bound. Maps below
  // it (the default synthetic bundle) are unaffected.
  size_t max_scene_points = 2'000'000;
  AlignOptions align;
  // The joint photometric step across overlapping images after the image
  // jobs (joint_stage.h); runs when refine is on. A solve holds the gray of
  // each image in it, so the moving images are solved in batches of at most
  // joint_max_images images with their neighbours (~6 MB each at 1920x1200,
  // pyramid included); with joint.move_refined every image moves in one
  // solve, so larger sessions skip the step.
  JointPhotometricOptions joint;
  int joint_max_images = 600;
  // ... and at most this many moving images per solve (when the refined ones
  // hold): each is fitted to its neighbours' colors, not to the others'.
  int joint_max_moving = 4;
  int threads = 0;  // 0 = all cores
  bool progress = false;
  SceneOptions scene;
  NormalOptions normals;
  ImageColorizerOptions colorizer;
  ScoreOptions score;
  ExposureOptions exposure;
  void Validate() const;
};

// An image's outcome: its pose refined, kept coarse (refinement off or
// rejected), or its job failed (no candidates).
enum class ImageStatus { kCoarse, kRefined, kFailed };
// "coarse", "refined", "failed": the spellings of report.json and the API.
const char* ImageStatusName(ImageStatus status);
// Throws limner::Error naming any other spelling.
ImageStatus ParseImageStatus(const std::string& name);

struct ImageResult {
  std::string name;
  std::string camera;
  ImageStatus status = ImageStatus::kCoarse;
  std::string message;  // why refinement was rejected or the job failed
  bool refine_attempted = false;
  AlignResult alignment;  // meaningful when refine_attempted
  bool joint_attempted = false;
  JointImageOutcome joint;  // meaningful when joint_attempted
  Rigid3d world_from_camera;
  Rigid3d world_from_camera_coarse;
  double reprojection_error_px = 0;
  size_t scene_points = 0;
  size_t candidates = 0;
  size_t points_colored = 0;  // points whose chosen color came from this image
  float exposure_gain = 1.0f;
  double time_ms = 0;
};

struct ColorizeResult {
  std::vector<ImageResult> images;
  std::vector<CandidateList> candidates;  // per image, scored
  ScoreNormalizers normalizers;
  MergedColors merged;
  MergeMode merge = MergeMode::kReliability;
  size_t points = 0;
  double normals_ms = 0, images_ms = 0, merge_ms = 0;
  double joint_ms = 0;  // the joint photometric stage, recoloring included
};

using ProgressFn = std::function<void(const std::string&)>;

// Receives an image job's candidates in runs, as they are produced, so a
// caller can spill them instead of holding the whole list: a huge image's
// candidates (a fifth of a 100 M-point map) would not fit a job's budget.
// Each run is sorted by point (stable); the job's list is the runs'
// concatenation stable-sorted by point, which is a single run's order as it
// is when the scene is colored in one pass. The sink may take the run's
// contents (it is cleared after the call).
using CandidateSink = std::function<void(CandidateList* run)>;

// The stages ColorizeBundle runs, callable one at a time so the daemon can
// run each image as its own persistent job and still produce exactly what
// ColorizeBundle produces on the same input:
//   PrepareSession (normals) -> RunImageJob(i) for every image, in any order
//   and on any thread -> FinishSession (scoring, exposure, merge).
struct PreparedSession {
  const PointCloud* map = nullptr;  // not owned; must outlive the session
  SurfaceGeometry geometry;
  double normals_ms = 0;
};

PreparedSession PrepareSession(const PointCloud& map, const ColorizeOptions& options);

// Refines (when options.refine) and colorizes image `index` of the session's
// image list; single-threaded. Returns the image's result; `candidates` gets
// its unscored candidates. Throws limner::Error (undecodable image, size
// mismatch); the caller decides whether that fails the session.
ImageResult RunImageJob(const PreparedSession& session, const BundleImage& image,
                        const Camera& camera, size_t index, const ColorizeOptions& options,
                        CandidateList* candidates);

// The per-image stage both paths share: the alignment scene (with margin, at
// the coarse pose) and the coloring scene (at the final pose) come from
// `scenes`, the in-memory map or the tile store.
ImageResult RunImageJob(const SceneSource& scenes, const BundleImage& image, const Camera& camera,
                        size_t index, const ColorizeOptions& options, CandidateList* candidates);
// The same job streaming its candidates to `sink` (see CandidateSink); the
// result's `candidates` counts them all.
ImageResult RunImageJob(const SceneSource& scenes, const BundleImage& image, const Camera& camera,
                        size_t index, const ColorizeOptions& options, const CandidateSink& sink);

// Colors image `index` again at result.world_from_camera with its
// reprojection error (after the joint stage moved it): no refinement. Returns
// `result` with the new scene and candidate counts, its time added.
ImageResult RecolorImageJob(const SceneSource& scenes, const BundleImage& image,
                            const Camera& camera, size_t index, const ColorizeOptions& options,
                            const ImageResult& result, const CandidateSink& sink);

// The order RunImageJob's CandidateList overload returns: the runs a sink
// received, concatenated, stable-sorted by point when there are several.
void SortCandidateRuns(size_t num_runs, CandidateList* candidates);

// The SceneOptions of the alignment scene (options.scene widened by the
// alignment margin); the store's frustum query uses the same.
SceneOptions AlignmentSceneOptions(const ColorizeOptions& options);

// An image whose job failed: it contributes no candidates.
ImageResult FailedImageResult(const BundleImage& image, const std::string& message);

// Scores result->candidates, estimates exposure gains and merges.
// result->images and result->candidates must hold one entry per image.
void FinishSession(size_t num_points, const ColorizeOptions& options, ColorizeResult* result);

// Decodes an image and checks it against its camera, with the messages a
// job would fail with (for checking uploads early). camera may be null.
void CheckImageFile(const std::string& path, const Camera* camera);

// Runs every stage on an in-memory map. Throws limner::Error on bad input.
ColorizeResult ColorizeBundle(const Bundle& bundle, const PointCloud& map,
                              const ColorizeOptions& options);

// Re-merges existing scored candidates in another mode (no recomputation).
MergedColors Remerge(const ColorizeResult& result, MergeMode mode);

ColoredCloud ToColoredCloud(const PointCloud& map, const MergedColors& merged);

}  // namespace limner
