#include "engine/synth/eval.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <set>

#include "engine/color/scoring.h"
#include "engine/core/check.h"
#include "engine/core/stats.h"
#include "engine/io/bundle.h"
#include "engine/io/ply_io.h"
#include "engine/io/point_reader.h"
#include "engine/io/pose_io.h"
#include "engine/pipeline/report.h"

namespace limner {
namespace {

double Percentile(std::vector<uint16_t> v, double q) {
  if (v.empty()) return 0;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(q * v.size()));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

// Mean pixel displacement between the projections of the points the
// reference pose sees and the same points under the estimated pose.
double ReprojectionDisplacement(const PointCloud& map, const Camera& camera,
                                const Rigid3d& reference, const Rigid3d& estimate, int max_points) {
  const Rigid3d ref_cw = reference.Inverse(), est_cw = estimate.Inverse();
  std::vector<size_t> inside;
  for (size_t i = 0; i < map.size(); ++i) {
    Eigen::Vector2d uv;
    const Eigen::Vector3d pc = ref_cw * map.positions[i];
    if (pc.norm() > 60.0) continue;
    if (camera.Project(pc, &uv) && camera.InImage(uv)) inside.push_back(i);
  }
  if (inside.empty()) return 0;
  const size_t stride = std::max<size_t>(1, inside.size() / max_points);
  double sum = 0;
  size_t n = 0;
  for (size_t k = 0; k < inside.size(); k += stride) {
    Eigen::Vector2d a, b;
    camera.Project(ref_cw * map.positions[inside[k]], &a);
    if (!camera.Project(est_cw * map.positions[inside[k]], &b)) continue;
    sum += (a - b).norm();
    ++n;
  }
  return n ? sum / n : 0;
}

}  // namespace

std::string EvaluateColoring(const EvalOptions& options) {
  namespace fs = std::filesystem;
  const fs::path gt = fs::path(options.bundle_dir) / "ground_truth";
  LIMNER_CHECK(fs::is_directory(gt), gt.string() << ": no ground_truth directory in the bundle");
  const Bundle bundle = LoadBundle(options.bundle_dir);
  const PointCloud map = ReadMap(bundle.map_path);
  const ColoredCloud truth = ReadColoredPly((gt / "colors.ply").string());
  LIMNER_CHECK(truth.size() == map.size(), (gt / "colors.ply").string()
                                               << ": " << truth.size() << " rows but the map has "
                                               << map.size() << " points");
  std::vector<double> visible_images =
      ReadPlyProperty((gt / "colors.ply").string(), "visible_images");
  const ColoredCloud colored = ReadColoredPly(options.colored_path);

  // Color error over colored points; coverage over truly visible ones.
  std::vector<int32_t> image_of(map.size(), -1);
  std::vector<Rgb> rgb_of(map.size());
  for (size_t k = 0; k < colored.size(); ++k) {
    const uint32_t i = colored.source_index[k];
    LIMNER_CHECK(i < map.size(), options.colored_path << ": row " << k << " has source_index " << i
                                                      << " beyond the map's " << map.size()
                                                      << " points");
    // A colored map of another bundle can have indices in range: its points
    // must also sit where this map's do (colored.ply keeps the coordinates;
    // 1 cm allows for float storage of large coordinates).
    const double off = (colored.positions[k] - map.positions[i]).norm();
    LIMNER_CHECK(off <= 0.01 + 1e-6 * map.positions[i].norm(),
                 options.colored_path << ": row " << k << " (source_index " << i << ") lies " << off
                                      << " m from map point " << i << " of " << bundle.map_path
                                      << ": this colored map was not made from this bundle");
    image_of[i] = colored.image_id.empty() ? 0 : colored.image_id[k];
    rgb_of[i] = colored.rgb[k];
  }
  double err[3] = {0, 0, 0};
  // Per source image: where the error comes from, to tell a misaligned image
  // from an inherently hard one.
  std::vector<double> image_err(bundle.images.size(), 0.0);
  std::vector<size_t> image_count(bundle.images.size(), 0);
  std::vector<uint16_t> point_err;
  point_err.reserve(colored.size());
  size_t colored_count = 0, visible = 0, visible_colored = 0, colored_not_visible = 0;
  for (size_t i = 0; i < map.size(); ++i) {
    const bool is_visible = visible_images[i] > 0;
    visible += is_visible;
    if (image_of[i] < 0) continue;
    ++colored_count;
    visible_colored += is_visible;
    colored_not_visible += !is_visible;
    int e = 0;
    for (int c = 0; c < 3; ++c) {
      const int d = std::abs(int(rgb_of[i][c]) - int(truth.rgb[i][c]));
      err[c] += d;
      e += d;
    }
    point_err.push_back(static_cast<uint16_t>(e));
    if (static_cast<size_t>(image_of[i]) < image_err.size()) {
      image_err[image_of[i]] += e / 3.0;
      ++image_count[image_of[i]];
    }
  }
  nlohmann::json out;
  const double denom = std::max<size_t>(1, colored_count);
  out["color_error"] = {{"red", err[0] / denom},
                        {"green", err[1] / denom},
                        {"blue", err[2] / denom},
                        {"overall", (err[0] + err[1] + err[2]) / (3 * denom)},
                        {"p50", Percentile(point_err, 0.50) / 3.0},
                        {"p90", Percentile(point_err, 0.90) / 3.0},
                        {"p99", Percentile(point_err, 0.99) / 3.0}};
  out["points"] = map.size();
  out["colored"] = colored_count;
  out["visible"] = visible;
  out["colored_not_visible"] = colored_not_visible;
  out["coverage"] = visible ? double(visible_colored) / visible : 0.0;

  // Pose errors against the reference, for the report's poses (or coarse).
  const std::vector<NamedPose> reference = ReadImagePoses((gt / "reference_poses.txt").string());
  std::map<std::string, Rigid3d> estimate;
  std::map<std::string, std::string> status;
  if (!options.report_path.empty()) {
    std::set<std::string> names;
    for (const BundleImage& im : bundle.images) names.insert(im.name);
    for (const ReportImage& r : ReadReportImages(options.report_path)) {
      LIMNER_CHECK(names.count(r.name), options.report_path
                                            << ": image '" << r.name << "' is not in the bundle "
                                            << options.bundle_dir
                                            << ": this report was not made from this bundle");
      estimate[r.name] = r.world_from_camera;
      status[r.name] = r.status;
    }
  } else {
    for (const BundleImage& im : bundle.images) estimate[im.name] = im.world_from_camera_coarse;
  }
  std::map<std::string, const BundleImage*> by_name;
  for (const BundleImage& im : bundle.images) by_name[im.name] = &im;
  nlohmann::json images = nlohmann::json::array();
  std::vector<double> rot, trans, disp;
  for (const NamedPose& ref : reference) {
    auto it = estimate.find(ref.name);
    auto bt = by_name.find(ref.name);
    if (it == estimate.end() || bt == by_name.end()) continue;
    const Camera& camera = bundle.cameras.at(bt->second->camera);
    const double r = RotationDistanceDeg(ref.pose.rotation, it->second.rotation);
    const double t = (ref.pose.translation - it->second.translation).norm() * 100.0;
    const double d =
        ReprojectionDisplacement(map, camera, ref.pose, it->second, options.max_points_per_image);
    rot.push_back(r), trans.push_back(t), disp.push_back(d);
    nlohmann::json j = {{"name", ref.name},
                        {"rotation_error_deg", r},
                        {"translation_error_cm", t},
                        {"reprojection_displacement_px", d}};
    if (status.count(ref.name)) j["status"] = status[ref.name];
    const size_t id = bt->second - bundle.images.data();
    j["points_colored"] = image_count[id];
    j["color_error"] = image_count[id] ? image_err[id] / image_count[id] : 0.0;
    images.push_back(std::move(j));
  }
  out["poses"] = {{"source", options.report_path.empty() ? "bundle coarse poses" : "report"},
                  {"median_rotation_error_deg", Median(rot)},
                  {"median_translation_error_cm", Median(trans)},
                  {"median_reprojection_displacement_px", Median(disp)},
                  {"images", std::move(images)}};
  return out.dump(2) + "\n";
}

}  // namespace limner
