#include "engine/pipeline/pipeline.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <mutex>
#include <opencv2/imgcodecs.hpp>

#include "engine/core/check.h"
#include "engine/core/clock.h"
#include "engine/core/parallel.h"
#include "engine/pipeline/image_file.h"
#include "engine/pipeline/joint_stage.h"

namespace limner {
namespace {

// Rows a coloring strip reaches past its own: more than the largest splat
// (max_splat_cells x cell_px = 24 px by default) plus the edge mask's reach
// (second difference and dilation, a few cells) plus bilinear sampling, and
// more than the border margin (16 px), so no row of a strip's own is flagged
// at a cut.
constexpr int kStripOverlapPx = 32;

cv::Mat LoadImageChecked(const std::string& path, const Camera* camera) {
  cv::Mat pixels = DecodeImageFile(path, cv::IMREAD_COLOR);
  LIMNER_CHECK(!pixels.empty(), path << ": cannot decode image (not a PNG/JPEG, or corrupt)");
  if (camera != nullptr)
    LIMNER_CHECK(pixels.cols == camera->width && pixels.rows == camera->height,
                 path << ": image is " << pixels.cols << "x" << pixels.rows << " but camera '"
                      << camera->name << "' is " << camera->width << "x" << camera->height);
  return pixels;
}

// Aligns the image against a scene cut at its coarse pose with a margin; on
// rejection the coarse pose stays, with a reprojection error that makes its
// colors lose.
void RefinePose(const SceneSource& scenes, const Camera& camera, const ImageView& view,
                const ColorizeOptions& options, ImageResult* r) {
  SceneOptions scene_options = AlignmentSceneOptions(options);
  // A huge scene (a 100 M-point map) is thinned for the alignment only: its
  // edges and intensity statistics need far fewer points than the coloring.
  const size_t estimate = scenes.EstimatePoints(camera, r->world_from_camera_coarse, scene_options);
  if (options.max_scene_points > 0 && estimate > options.max_scene_points)
    scene_options.sample_fraction = double(options.max_scene_points) / double(estimate);
  Scene scene;
  scenes.Extract(camera, r->world_from_camera_coarse, scene_options, &scene);
  r->refine_attempted = true;
  r->alignment = AlignImage(scene, camera, r->world_from_camera_coarse, view, options.align);
  r->status = r->alignment.refined ? ImageStatus::kRefined : ImageStatus::kCoarse;
  r->message = r->alignment.reason;
  if (r->alignment.refined) {
    r->world_from_camera = r->alignment.world_from_camera;
    r->reprojection_error_px = r->alignment.reprojection_error_px;
  } else {
    r->reprojection_error_px =
        std::max<double>(options.rejected_reprojection_px, r->alignment.reprojection_error_px);
  }
}

// Colors the image. A scene of more than max_scene_points is cut into
// horizontal strips of the image, each colored with its own crop of the
// camera and image: visibility is local in the image (splats, the edge mask
// and bilinear sampling reach a few cells), so a strip cut with an overlap
// wider than those reaches, keeping only the candidates in its own rows,
// gives the candidates a whole-image pass gives, with a fraction of the
// memory.
size_t ColorizeFromSource(const SceneSource& scenes, const Camera& camera,
                          const Rigid3d& world_from_camera, const ImageView& view, uint16_t index,
                          float reprojection_px, const ColorizeOptions& options,
                          const CandidateSink& sink, size_t* num_candidates) {
  *num_candidates = 0;
  const size_t estimate = scenes.EstimatePoints(camera, world_from_camera, options.scene);
  // Twice the bare ratio: points crowd in some rows (the ground below the
  // horizon), and each strip carries its overlap.
  const int strips =
      options.max_scene_points == 0 || estimate <= options.max_scene_points
          ? 1
          : static_cast<int>(std::min<size_t>(
                camera.height / (2 * kStripOverlapPx),
                2 * ((estimate + options.max_scene_points - 1) / options.max_scene_points)));
  CandidateList part;
  if (strips <= 1) {
    Scene scene;
    scenes.Extract(camera, world_from_camera, options.scene, &scene);
    ColorizeImage(scene, camera, world_from_camera, view, index, reprojection_px, options.colorizer,
                  &part);
    *num_candidates = part.size();
    sink(&part);
    return scene.size();
  }
  size_t scene_points = 0;
  // Strip borders on multiples of the overlap (itself a multiple of the
  // z-buffer cell), so the cells of a strip are the whole image's cells.
  const int step = std::max(kStripOverlapPx, (camera.height / strips + kStripOverlapPx - 1) /
                                                 kStripOverlapPx * kStripOverlapPx);
  for (int core0 = 0; core0 < camera.height; core0 += step) {
    const int core1 = std::min(camera.height, core0 + step);
    const int y0 = std::max(0, core0 - kStripOverlapPx);
    const int y1 = std::min(camera.height, core1 + kStripOverlapPx);
    Camera crop = camera;  // max_r2 stays the whole image's (no Finalize)
    crop.height = y1 - y0;
    crop.cy = camera.cy - y0;
    const ImageView crop_view{view.data + static_cast<size_t>(y0) * view.step, view.width, y1 - y0,
                              view.step};
    {
      Scene scene;
      scenes.Extract(crop, world_from_camera, options.scene, &scene);
      part.clear();
      ColorizeImage(scene, crop, world_from_camera, crop_view, index, reprojection_px,
                    options.colorizer, &part);
      scene_points += scene.size();
    }  // the strip's scene goes before its candidates are handed on
    // The strip's own rows, in place; the border flag of the image's top
    // and bottom rows is the strip's where they coincide, and never set at
    // a cut.
    size_t kept = 0;
    for (Candidate c : part) {
      c.v += static_cast<float>(y0);
      if (c.v >= core0 && c.v < core1) part[kept++] = c;
    }
    part.resize(kept);
    // Stable per run: a k-way merge of the runs (ties to the earlier run)
    // is then the stable sort of their concatenation.
    // (Usually sorted already, scenes being in point order; stable_sort
    // would still take a buffer as large as the strip's candidates.)
    const auto by_point = [](const Candidate& a, const Candidate& b) { return a.point < b.point; };
    if (!std::is_sorted(part.begin(), part.end(), by_point))
      std::stable_sort(part.begin(), part.end(), by_point);
    *num_candidates += part.size();
    sink(&part);
    // Not kept for the next strip: the largest strip's candidates would
    // stay resident under every later one.
    CandidateList().swap(part);
  }
  return scene_points;
}

// Colors the image at r's pose with r's reprojection error; fills r's
// scene and candidate counts.
void ColorizeResultImage(const SceneSource& scenes, const Camera& camera, const ImageView& view,
                         size_t index, const ColorizeOptions& options, const CandidateSink& sink,
                         ImageResult* r) {
  r->scene_points = ColorizeFromSource(
      scenes, camera, r->world_from_camera, view, static_cast<uint16_t>(index),
      static_cast<float>(r->reprojection_error_px), options,
      [&](CandidateList* run) {
        sink(run);
        run->clear();
      },
      &r->candidates);
}

}  // namespace

SceneOptions AlignmentSceneOptions(const ColorizeOptions& options) {
  SceneOptions scene_options = options.scene;
  scene_options.frustum_margin_px =
      std::max(scene_options.frustum_margin_px, options.align_frustum_margin_px);
  return scene_options;
}

const char* ImageStatusName(ImageStatus status) {
  switch (status) {
    case ImageStatus::kRefined:
      return "refined";
    case ImageStatus::kFailed:
      return "failed";
    case ImageStatus::kCoarse:
      break;
  }
  return "coarse";
}

ImageStatus ParseImageStatus(const std::string& name) {
  if (name == "coarse") return ImageStatus::kCoarse;
  if (name == "refined") return ImageStatus::kRefined;
  if (name == "failed") return ImageStatus::kFailed;
  LIMNER_THROW("unknown image status '" << name << "' (expected coarse, refined or failed)");
}

void ColorizeOptions::Validate() const {
  LIMNER_CHECK(std::isfinite(prior_reprojection_px) && prior_reprojection_px >= 0,
               "prior_reprojection_px must be >= 0");
  LIMNER_CHECK(std::isfinite(rejected_reprojection_px) && rejected_reprojection_px >= 0,
               "rejected_reprojection_px must be >= 0");
  LIMNER_CHECK(align_frustum_margin_px >= 0, "align_frustum_margin_px must be >= 0");
  LIMNER_CHECK(threads >= 0, "threads must be >= 0, got " << threads);
  {
    const VisibilityOptions& v = colorizer.visibility;
    const int reach = (v.max_splat_cells + 2 + v.edge_dilate_cells) * v.cell_px + 1;
    LIMNER_CHECK(
        max_scene_points == 0 || (reach < kStripOverlapPx && v.border_px < kStripOverlapPx &&
                                  kStripOverlapPx % v.cell_px == 0),
        "visibility reaches " << reach << " px, past the coloring strips' overlap of "
                              << kStripOverlapPx << " px: set max_scene_points to 0");
  }
  scene.Validate();
  normals.Validate();
  colorizer.Validate();
  score.Validate();
  exposure.Validate();
  if (refine) align.Validate();
  joint.Validate();
  LIMNER_CHECK(joint_max_images >= 2 && joint_max_images <= 65535,
               "joint_max_images must be in [2, 65535], got " << joint_max_images);
  LIMNER_CHECK(joint_max_moving >= 1, "joint_max_moving must be >= 1, got " << joint_max_moving);
}

PreparedSession PrepareSession(const PointCloud& map, const ColorizeOptions& options) {
  LIMNER_CHECK(map.size() > 0, "the map holds no points");
  LIMNER_CHECK(map.size() < (1ull << 32), "maps of 2^32 points or more need the tile store");
  const auto t0 = std::chrono::steady_clock::now();
  PreparedSession session;
  session.map = &map;
  NormalOptions normal_options = options.normals;
  normal_options.threads = options.threads;
  session.geometry = EstimateSurfaceGeometry(map, normal_options);
  session.normals_ms = MsSince(t0);
  return session;
}

ImageResult RunImageJob(const PreparedSession& session, const BundleImage& entry,
                        const Camera& camera, size_t index, const ColorizeOptions& options,
                        CandidateList* candidates) {
  const PointCloud& map = *session.map;
  const InMemorySceneSource scenes(session.geometry,
                                   map.intensity.empty() ? nullptr : &map.intensity);
  return RunImageJob(scenes, entry, camera, index, options, candidates);
}

ImageResult RunImageJob(const SceneSource& scenes, const BundleImage& entry, const Camera& camera,
                        size_t index, const ColorizeOptions& options, CandidateList* candidates) {
  candidates->clear();
  size_t runs = 0;
  ImageResult r = RunImageJob(scenes, entry, camera, index, options, [&](CandidateList* run) {
    if (candidates->empty())
      candidates->swap(*run);
    else
      candidates->insert(candidates->end(), run->begin(), run->end());
    ++runs;
  });
  SortCandidateRuns(runs, candidates);
  return r;
}

ImageResult RunImageJob(const SceneSource& scenes, const BundleImage& entry, const Camera& camera,
                        size_t index, const ColorizeOptions& options, const CandidateSink& sink) {
  LIMNER_CHECK(index < 65535, "at most 65534 images per session");
  const auto job_start = std::chrono::steady_clock::now();
  ImageResult r;
  r.name = entry.name;
  r.camera = entry.camera;
  r.world_from_camera_coarse = entry.world_from_camera_coarse;
  r.world_from_camera = entry.world_from_camera_coarse;
  r.reprojection_error_px = options.prior_reprojection_px;
  r.status = ImageStatus::kCoarse;
  const cv::Mat pixels = LoadImageChecked(entry.path, &camera);
  const ImageView view{pixels.data, pixels.cols, pixels.rows, pixels.step};
  if (options.refine) RefinePose(scenes, camera, view, options, &r);
  ColorizeResultImage(scenes, camera, view, index, options, sink, &r);
  r.time_ms = MsSince(job_start);
  return r;
}

ImageResult RecolorImageJob(const SceneSource& scenes, const BundleImage& entry,
                            const Camera& camera, size_t index, const ColorizeOptions& options,
                            const ImageResult& result, const CandidateSink& sink) {
  LIMNER_CHECK(index < 65535, "at most 65534 images per session");
  const auto job_start = std::chrono::steady_clock::now();
  ImageResult r = result;
  const cv::Mat pixels = LoadImageChecked(entry.path, &camera);
  const ImageView view{pixels.data, pixels.cols, pixels.rows, pixels.step};
  ColorizeResultImage(scenes, camera, view, index, options, sink, &r);
  r.time_ms += MsSince(job_start);
  return r;
}

void SortCandidateRuns(size_t num_runs, CandidateList* candidates) {
  if (num_runs <= 1) return;
  std::stable_sort(candidates->begin(), candidates->end(),
                   [](const Candidate& a, const Candidate& b) { return a.point < b.point; });
}

ImageResult FailedImageResult(const BundleImage& image, const std::string& message) {
  ImageResult r;
  r.name = image.name;
  r.camera = image.camera;
  r.world_from_camera_coarse = image.world_from_camera_coarse;
  r.world_from_camera = image.world_from_camera_coarse;
  r.status = ImageStatus::kFailed;
  r.message = message;
  return r;
}

void FinishSession(size_t num_points, const ColorizeOptions& options, ColorizeResult* result) {
  LIMNER_CHECK(result->images.size() == result->candidates.size(),
               "FinishSession: " << result->images.size() << " images but "
                                 << result->candidates.size() << " candidate lists");
  const auto t0 = std::chrono::steady_clock::now();
  result->points = num_points;
  result->merge = options.merge;
  result->normalizers = ComputeNormalizers(result->candidates, options.score);
  ScoreCandidates(result->normalizers, options.score, &result->candidates, options.threads);
  const std::vector<float> gains =
      EstimateExposureGains(num_points, result->candidates, options.exposure);
  for (size_t i = 0; i < result->images.size(); ++i) {
    result->images[i].exposure_gain = gains[i];
    result->images[i].points_colored = 0;
  }
  result->merged = MergeCandidates(num_points, result->candidates, gains, options.merge);
  for (int32_t id : result->merged.image_id)
    if (id >= 0) ++result->images[id].points_colored;
  result->merge_ms = MsSince(t0);
}

void CheckImageFile(const std::string& path, const Camera* camera) {
  LoadImageChecked(path, camera);
}

ColorizeResult ColorizeBundle(const Bundle& bundle, const PointCloud& map,
                              const ColorizeOptions& options) {
  options.Validate();
  LIMNER_CHECK(map.size() > 0, bundle.map_path << ": the map holds no points");
  LIMNER_CHECK(bundle.images.size() < 65535, "at most 65534 images per session");
  auto say = [&](const std::string& line) {
    if (options.progress) std::fprintf(stderr, "%s\n", line.c_str());
  };

  ColorizeResult result;
  say("colorize: estimating normals for " + std::to_string(map.size()) + " points");
  const PreparedSession session = PrepareSession(map, options);
  result.normals_ms = session.normals_ms;

  const size_t num_images = bundle.images.size();
  result.images.resize(num_images);
  result.candidates.resize(num_images);
  const auto t0 = std::chrono::steady_clock::now();
  std::mutex progress_mutex;
  size_t done = 0;
  // One scene job per image; each job is single-threaded, jobs run in parallel.
  ParallelFor(
      num_images, options.threads,
      [&](size_t begin, size_t end) {
        for (size_t i = begin; i < end; ++i) {
          const BundleImage& entry = bundle.images[i];
          ImageResult& r = result.images[i];
          r = RunImageJob(session, entry, bundle.cameras.at(entry.camera), i, options,
                          &result.candidates[i]);
          std::lock_guard<std::mutex> lock(progress_mutex);
          ++done;
          say("colorize: image " + std::to_string(done) + "/" + std::to_string(num_images) + " " +
              entry.name + ": " + ImageStatusName(r.status) +
              (r.alignment.method == AlignMethod::kRoad ? " (road fallback)" : "") + ", " +
              std::to_string(r.candidates) + " candidates");
        }
      },
      1);
  result.images_ms = MsSince(t0);

  {
    const auto joint_t0 = std::chrono::steady_clock::now();
    const JointStageResult joint = RunJointStage(
        bundle.images, bundle.cameras,
        [&](size_t i, const std::function<void(const CandidateList&)>& consume) {
          consume(result.candidates[i]);
        },
        options, &result.images);
    if (joint.ran)
      say("colorize: joint photometric step: " + std::to_string(joint.points) + " shared points, " +
          std::to_string(joint.moved.size()) + " images moved");
    const InMemorySceneSource scenes(session.geometry,
                                     map.intensity.empty() ? nullptr : &map.intensity);
    ParallelFor(
        joint.moved.size(), options.threads,
        [&](size_t begin, size_t end) {
          for (size_t k = begin; k < end; ++k) {
            const size_t i = joint.moved[k];
            const BundleImage& entry = bundle.images[i];
            CandidateList& list = result.candidates[i];
            list.clear();
            size_t runs = 0;
            result.images[i] = RecolorImageJob(scenes, entry, bundle.cameras.at(entry.camera), i,
                                               options, result.images[i], [&](CandidateList* run) {
                                                 list.insert(list.end(), run->begin(), run->end());
                                                 ++runs;
                                               });
            SortCandidateRuns(runs, &list);
          }
        },
        1);
    result.joint_ms = MsSince(joint_t0);
  }

  FinishSession(map.size(), options, &result);
  say("colorize: " + std::to_string(result.merged.colored) + " of " + std::to_string(map.size()) +
      " points colored (" + MergeModeName(options.merge) + ")");
  return result;
}

MergedColors Remerge(const ColorizeResult& result, MergeMode mode) {
  std::vector<float> gains;
  for (const auto& image : result.images) gains.push_back(image.exposure_gain);
  return MergeCandidates(result.points, result.candidates, gains, mode);
}

ColoredCloud ToColoredCloud(const PointCloud& map, const MergedColors& merged) {
  ColoredCloud out;
  out.positions = map.positions;
  out.rgb = merged.rgb;
  out.image_id = merged.image_id;
  out.score = merged.score;
  out.source_index.resize(map.size());
  for (size_t i = 0; i < map.size(); ++i) out.source_index[i] = static_cast<uint32_t>(i);
  return out;
}

}  // namespace limner
