#include "engine/pipeline.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <mutex>
#include <opencv2/imgcodecs.hpp>

#include "engine/core/check.h"
#include "engine/parallel.h"

namespace limner {
namespace {

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

cv::Mat LoadImageChecked(const std::string& path, const Camera* camera) {
  cv::Mat pixels = cv::imread(path, cv::IMREAD_COLOR);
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
void RefinePose(const SurfaceGeometry& geometry, const std::vector<float>* intensity,
                const Camera& camera, const ImageView& view, const ColorizeOptions& options,
                ImageResult* r) {
  SceneOptions scene_options = options.scene;
  scene_options.frustum_margin_px =
      std::max(scene_options.frustum_margin_px, options.align_frustum_margin_px);
  Scene scene;
  ExtractScene(geometry, intensity, 0, camera, r->world_from_camera_coarse, scene_options, &scene);
  r->refine_attempted = true;
  r->alignment = AlignImage(scene, camera, r->world_from_camera_coarse, view, options.align);
  r->status = r->alignment.status;
  r->message = r->alignment.reason;
  if (r->alignment.status == "refined") {
    r->world_from_camera = r->alignment.world_from_camera;
    r->reprojection_error_px = r->alignment.reprojection_error_px;
  } else {
    r->reprojection_error_px =
        std::max<double>(options.rejected_reprojection_px, r->alignment.reprojection_error_px);
  }
}

}  // namespace

void ColorizeOptions::Validate() const {
  LIMNER_CHECK(std::isfinite(prior_reprojection_px) && prior_reprojection_px >= 0,
               "prior_reprojection_px must be >= 0");
  LIMNER_CHECK(std::isfinite(rejected_reprojection_px) && rejected_reprojection_px >= 0,
               "rejected_reprojection_px must be >= 0");
  LIMNER_CHECK(align_frustum_margin_px >= 0, "align_frustum_margin_px must be >= 0");
  LIMNER_CHECK(threads >= 0, "threads must be >= 0, got " << threads);
  scene.Validate();
  normals.Validate();
  colorizer.Validate();
  score.Validate();
  exposure.Validate();
  if (refine) align.Validate();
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
  LIMNER_CHECK(index < 65535, "at most 65534 images per session");
  const auto job_start = std::chrono::steady_clock::now();
  ImageResult r;
  r.name = entry.name;
  r.camera = entry.camera;
  r.world_from_camera_coarse = entry.world_from_camera_coarse;
  r.world_from_camera = entry.world_from_camera_coarse;
  r.reprojection_error_px = options.prior_reprojection_px;
  r.status = "coarse";
  const cv::Mat pixels = LoadImageChecked(entry.path, &camera);
  const ImageView view{pixels.data, pixels.cols, pixels.rows, pixels.step};
  const PointCloud& map = *session.map;
  const std::vector<float>* intensity = map.intensity.empty() ? nullptr : &map.intensity;
  Scene scene;
  if (options.refine) RefinePose(session.geometry, intensity, camera, view, options, &r);
  ExtractScene(session.geometry, intensity, 0, camera, r.world_from_camera, options.scene, &scene);
  candidates->clear();
  ColorizeImage(scene, camera, r.world_from_camera, view, static_cast<uint16_t>(index),
                static_cast<float>(r.reprojection_error_px), options.colorizer, candidates);
  r.scene_points = scene.size();
  r.candidates = candidates->size();
  r.time_ms = MsSince(job_start);
  return r;
}

ImageResult FailedImageResult(const BundleImage& image, const std::string& message) {
  ImageResult r;
  r.name = image.name;
  r.camera = image.camera;
  r.world_from_camera_coarse = image.world_from_camera_coarse;
  r.world_from_camera = image.world_from_camera_coarse;
  r.status = "failed";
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
              entry.name + ": " + r.status + ", " + std::to_string(r.candidates) + " candidates");
        }
      },
      1);
  result.images_ms = MsSince(t0);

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
