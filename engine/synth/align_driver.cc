#include "engine/synth/align_driver.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <iomanip>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "engine/align/image_edges.h"
#include "engine/align/lidar_edges.h"
#include "engine/color/scene.h"
#include "engine/color/surface_geometry.h"
#include "engine/core/check.h"
#include "engine/io/bundle.h"
#include "engine/io/point_reader.h"
#include "engine/io/pose_io.h"

namespace limner {
namespace {

double MedianDisplacement(const Scene& scene, const Camera& camera, const Rigid3d& a,
                          const Rigid3d& b) {
  const Rigid3d ca = a.Inverse(), cb = b.Inverse();
  std::vector<double> d;
  const size_t stride = std::max<size_t>(1, scene.size() / 20000);
  for (size_t i = 0; i < scene.size(); i += stride) {
    const Eigen::Vector3d p = scene.origin + scene.positions[i].cast<double>();
    Eigen::Vector2d ua, ub;
    if (!camera.Project(ca * p, &ua) || !camera.Project(cb * p, &ub)) continue;
    if (!camera.InImage(ua) || !camera.InImage(ub)) continue;
    d.push_back((ua - ub).norm());
  }
  if (d.empty()) return 0;
  std::nth_element(d.begin(), d.begin() + d.size() / 2, d.end());
  return d[d.size() / 2];
}

// Image edges (gray), LiDAR depth edges (red) and intensity edges (green)
// projected at `pose`.
void WriteOverlay(const std::string& path, const cv::Mat& img, const Scene& scene,
                  const Camera& camera, const Rigid3d& world_from_camera) {
  ImageEdgePyramid pyr;
  pyr.Build(ImageView{img.data, img.cols, img.rows, img.step}, ImageEdgeOptions());
  const DistanceLevel& l0 = pyr.level(0);
  cv::Mat out(img.rows, img.cols, CV_8UC3);
  cv::Mat gray;
  cv::cvtColor(img, gray, cv::COLOR_BGR2GRAY);
  for (int y = 0; y < img.rows; ++y)
    for (int x = 0; x < img.cols; ++x) {
      const uint8_t g = gray.at<uint8_t>(y, x) / 3;
      const bool e = l0.dt[static_cast<size_t>(y) * l0.width + x] < 0.5f;
      out.at<cv::Vec3b>(y, x) = e ? cv::Vec3b(255, 255, 255) : cv::Vec3b(g, g, g);
    }
  const Rigid3d cw = world_from_camera.Inverse();
  const Eigen::Matrix3d R = cw.rotation.toRotationMatrix();
  const Eigen::Vector3d t = cw * scene.origin;
  LidarEdges edges;
  ExtractLidarEdges(scene, camera, R, t, LidarEdgeOptions(), &edges);
  for (size_t i = 0; i < edges.size(); ++i) {
    const Eigen::Vector3d pc = R * edges.points[i].cast<double>() + t;
    Eigen::Vector2d uv;
    if (!camera.Project(pc, &uv) || !camera.InImage(uv)) continue;
    const cv::Scalar color =
        edges.kind[i] == kDepthEdge ? cv::Scalar(0, 0, 255) : cv::Scalar(0, 255, 0);
    cv::circle(out, cv::Point(static_cast<int>(uv.x()), static_cast<int>(uv.y())), 2, color, -1);
  }
  cv::imwrite(path, out);
}

void WriteIntensity(const std::string& path, const cv::Mat& img, const Scene& scene,
                    const Camera& camera, const Rigid3d& world_from_camera) {
  if (scene.intensity.empty()) return;
  std::vector<float> v = scene.intensity;
  std::sort(v.begin(), v.end());
  const float lo = v[v.size() / 50], hi = v[v.size() * 49 / 50];
  cv::Mat out(img.rows, img.cols, CV_8UC3, cv::Scalar(0, 0, 0));
  const Rigid3d cw = world_from_camera.Inverse();
  for (size_t i = 0; i < scene.size(); ++i) {
    Eigen::Vector2d uv;
    if (!camera.Project(cw * (scene.origin + scene.positions[i].cast<double>()), &uv) ||
        !camera.InImage(uv))
      continue;
    const int g = std::clamp(static_cast<int>(255 * (scene.intensity[i] - lo) / (hi - lo)), 0, 255);
    cv::circle(out, cv::Point(static_cast<int>(uv.x()), static_cast<int>(uv.y())), 1,
               cv::Scalar(g, g, 255 - g), -1);
  }
  cv::imwrite(path, out);
}

// The ground points of the road-marking check at `pose`: the brightest
// tenth in yellow (paint, if the pose is right), the rest in blue.
void WriteMarkings(const std::string& path, const cv::Mat& img, const Scene& scene,
                   const Camera& camera, const Rigid3d& ground_pose, const Rigid3d& pose,
                   const MarkingOptions& options) {
  const MarkingPoints points = SelectMarkingPoints(scene, ground_pose, options);
  if (points.size() == 0) return;
  std::vector<double> v = points.intensity;
  std::nth_element(v.begin(), v.begin() + v.size() * 9 / 10, v.end());
  const double bright = v[v.size() * 9 / 10];
  cv::Mat out = img.clone();
  const Rigid3d cw = pose.Inverse();
  for (size_t i = 0; i < points.size(); ++i) {
    Eigen::Vector2d uv;
    if (!camera.Project(cw * points.world[i], &uv) || !camera.InImage(uv)) continue;
    const bool paint = points.intensity[i] > bright;
    cv::circle(out, cv::Point(cvRound(uv.x()), cvRound(uv.y())), paint ? 2 : 1,
               paint ? cv::Scalar(0, 255, 255) : cv::Scalar(255, 0, 0), -1);
  }
  cv::imwrite(path, out);
}

// The camera-frame rotation vector (degrees) that takes `from` to `to`.
Eigen::Vector3d RotCamDeg(const Rigid3d& from, const Rigid3d& to) {
  const Eigen::AngleAxisd e(from.rotation.inverse() * to.rotation);
  return e.axis() * e.angle() * 180.0 / M_PI;
}

MarkingAudit AuditMarkings(const Scene& scene, const Camera& camera, const cv::Mat& img,
                           const Rigid3d& start, const Rigid3d& reference, const Rigid3d& refined,
                           const MarkingOptions& options) {
  MarkingAudit a;
  MarkingImage image;
  image.Build(ImageView{img.data, img.cols, img.rows, img.step}, options);
  const MarkingPoints points = SelectMarkingPoints(scene, reference, options);
  a.ground_points = static_cast<int>(points.size());
  const MarkingScore at_reference = ScoreMarkings(points, camera, reference, image, options);
  a.points = at_reference.points;
  if (!at_reference.valid) return a;
  a.valid = true;
  a.ncc_reference = at_reference.ncc;
  const MarkingScore at_start = ScoreMarkings(points, camera, start, image, options);
  const MarkingScore at_refined = ScoreMarkings(points, camera, refined, image, options);
  a.start_valid = at_start.valid;
  a.refined_valid = at_refined.valid;
  a.ncc_start = at_start.ncc;
  a.ncc_refined = at_refined.ncc;
  const MarkingOptimum best = OptimizeMarkingRotation(points, camera, reference, image, options);
  a.ncc_optimum = best.score.ncc;
  a.optimum_rot_cam_deg = RotCamDeg(reference, best.world_from_camera);
  a.optimum_to_reference_deg =
      RotationDistanceDeg(best.world_from_camera.rotation, reference.rotation);
  a.optimum_to_refined_deg = RotationDistanceDeg(best.world_from_camera.rotation, refined.rotation);
  return a;
}

}  // namespace

std::vector<AlignEvalRow> EvaluateAlignmentOnBundle(const std::string& dir,
                                                    const AlignEvalOptions& options,
                                                    std::ostream* log) {
  namespace fs = std::filesystem;
  const Bundle bundle = LoadBundle(dir);
  std::map<std::string, Rigid3d> reference;
  const fs::path ref_path = fs::path(dir) / "ground_truth" / "reference_poses.txt";
  if (fs::exists(ref_path))
    for (const NamedPose& p : ReadImagePoses(ref_path.string())) reference[p.name] = p.pose;

  std::map<std::string, Rigid3d> compare;
  if (!options.compare_poses_path.empty())
    for (const NamedPose& p : ReadImagePoses(options.compare_poses_path)) compare[p.name] = p.pose;

  const PointCloud cloud = ReadMap(bundle.map_path);
  NormalOptions no;
  no.threads = 1;
  const SurfaceGeometry geometry = EstimateSurfaceGeometry(cloud, no);
  std::mt19937 rng(options.seed);
  std::normal_distribution<double> N(0, 1);
  auto random_unit = [&] {
    Eigen::Vector3d v(N(rng), N(rng), N(rng));
    return v.normalized();
  };

  std::vector<AlignEvalRow> rows;
  for (const BundleImage& im : bundle.images) {
    if (options.max_images > 0 && static_cast<int>(rows.size()) >= options.max_images) break;
    const Camera& camera = bundle.cameras.at(im.camera);
    AlignEvalRow row;
    row.name = im.name;
    Rigid3d start = im.world_from_camera_coarse;
    auto ref = reference.find(im.name);
    row.has_reference = ref != reference.end();
    if (row.has_reference && options.perturb_rotation_deg > 0) {
      start = PerturbCameraPose(ref->second,
                                random_unit() * options.perturb_rotation_deg * M_PI / 180.0,
                                random_unit() * options.perturb_translation_m);
    } else if (row.has_reference && options.rpy_start) {
      const double k = M_PI / 180.0;
      const Eigen::Quaterniond d(
          Eigen::AngleAxisd(options.roll_deg * k, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(options.pitch_deg * k, Eigen::Vector3d::UnitX()) *
          Eigen::AngleAxisd(options.yaw_deg * k, Eigen::Vector3d::UnitY()));
      start = Rigid3d(ref->second.rotation * d, ref->second.translation);
    }
    Scene scene;
    SceneOptions so;
    so.frustum_margin_px = options.frustum_margin_px;
    so.max_range_m = options.max_range_m;
    ExtractScene(geometry, &cloud.intensity, 0, camera, start, so, &scene);
    Scene reference_scene;
    const cv::Mat img = cv::imread(im.path, cv::IMREAD_COLOR);
    LIMNER_CHECK(!img.empty(), "cannot read " << im.path);
    const ImageView view{img.data, img.cols, img.rows, img.step};
    row.result = AlignImage(scene, camera, start, view, options.align);
    if (row.has_reference) {
      const Rigid3d& gt = ref->second;
      row.rot_before_deg = RotationDistanceDeg(start.rotation, gt.rotation);
      row.rot_after_deg = RotationDistanceDeg(row.result.world_from_camera.rotation, gt.rotation);
      row.trans_before_m = (start.translation - gt.translation).norm();
      row.trans_after_m = (row.result.world_from_camera.translation - gt.translation).norm();
      row.disp_before_px = MedianDisplacement(scene, camera, start, gt);
      row.disp_after_px = MedianDisplacement(scene, camera, row.result.world_from_camera, gt);
      row.error_rot_cam_deg = RotCamDeg(gt, row.result.world_from_camera);
      if (options.markings) {
        // Cut at the reference: the start's frustum can miss ground the
        // reference sees (3 deg is ~110 px here, past the margin).
        reference_scene = Scene();
        ExtractScene(geometry, &cloud.intensity, 0, camera, gt, so, &reference_scene);
        row.markings = AuditMarkings(reference_scene, camera, img, start, gt,
                                     row.result.world_from_camera, options.marking);
      }
    }
    if (auto c = compare.find(im.name); c != compare.end()) {
      const Rigid3d& refined = row.result.world_from_camera;
      row.has_compare = true;
      row.rot_to_compare_deg = RotationDistanceDeg(refined.rotation, c->second.rotation);
      row.disp_to_compare_px = MedianDisplacement(scene, camera, refined, c->second);
      if (row.has_reference) {
        row.compare_rot_to_reference_deg =
            RotationDistanceDeg(c->second.rotation, ref->second.rotation);
        row.compare_disp_to_reference_px =
            MedianDisplacement(scene, camera, c->second, ref->second);
      }
    }
    if (!options.debug_dir.empty()) {
      fs::create_directories(options.debug_dir);
      const std::string stem = (fs::path(options.debug_dir) / fs::path(im.name).stem()).string();
      WriteOverlay(stem + "_start.png", img, scene, camera, start);
      WriteOverlay(stem + "_after.png", img, scene, camera, row.result.world_from_camera);
      if (row.has_reference)
        WriteIntensity(stem + "_intensity.png", img, scene, camera, ref->second);
      if (row.has_reference) WriteOverlay(stem + "_reference.png", img, scene, camera, ref->second);
      if (row.has_reference && options.markings) {
        WriteMarkings(stem + "_markings_reference.png", img, reference_scene, camera, ref->second,
                      ref->second, options.marking);
        WriteMarkings(stem + "_markings_after.png", img, reference_scene, camera, ref->second,
                      row.result.world_from_camera, options.marking);
      }
    }
    if (log) {
      const AlignResult& r = row.result;
      *log << std::fixed << std::setprecision(3) << im.name << " "
           << (r.refined ? "refined" : "coarse") << " rot " << row.rot_before_deg << " -> "
           << row.rot_after_deg << " deg, trans " << row.trans_before_m << " -> "
           << row.trans_after_m << " m, disp " << row.disp_before_px << " -> " << row.disp_after_px
           << " px | reproj " << r.reprojection_error_px << " score " << r.score_before << " -> "
           << r.score_after << " edges " << r.edge_points << " (d " << r.depth_edge_points << ", i "
           << r.intensity_edge_points << ") img_edges " << r.image_edge_pixels << " inl "
           << r.inlier_fraction << " nid " << r.nid_before << " -> " << r.nid_after << " cond "
           << std::setprecision(6) << r.condition << std::setprecision(1) << " | " << r.time_ms
           << " ms (edges " << r.time_edges_ms << ", search " << r.time_search_ms << ", refine "
           << r.time_refine_ms << ", nid " << r.time_nid_ms << "/" << r.nid_evaluations
           << ") scene " << scene.size() << (r.reason.empty() ? "" : " | " + r.reason);
      if (r.road_tried) {
        const RoadStructureResult& q = r.road;
        *log << std::setprecision(3) << " | road " << (q.accepted ? "accepted" : "rejected")
             << " score " << q.score_start << " -> " << q.score << " (distinct basin "
             << q.runner_up << ") paint " << q.paint_ncc << " poles " << q.pole_z << " roll image "
             << q.roll_image_deg << " pose " << q.roll_pose_deg << " (" << q.ground_points
             << " ground, " << q.pole_points << " pole points, " << q.vertical_segments
             << " vertical segments, " << q.evaluations << " evaluations, " << std::setprecision(1)
             << q.time_ms << " ms)";
      }
      if (row.has_reference) {
        *log << std::setprecision(3) << " | stages";
        for (const auto& [stage, pose] : r.stage_poses)
          *log << " " << stage << " " << RotationDistanceDeg(pose.rotation, ref->second.rotation)
               << "/" << (pose.translation - ref->second.translation).norm();
        // The error's axis in the camera frame (x right, y down, z forward,
        // degrees) shows a systematic bias that one magnitude hides.
        const Eigen::Vector3d& w = row.error_rot_cam_deg;
        const Eigen::Vector3d dc = ref->second.rotation.inverse() *
                                   (r.world_from_camera.translation - ref->second.translation);
        *log << " | error rot_cam [" << w.x() << " " << w.y() << " " << w.z()
             << "] deg, trans_cam [" << dc.x() << " " << dc.y() << " " << dc.z() << "] m";
        const MarkingAudit& m = row.markings;
        if (m.valid)
          *log << " | markings ncc start " << m.ncc_start << " reference " << m.ncc_reference
               << " refined " << (m.refined_valid ? m.ncc_refined : NAN) << " best "
               << m.ncc_optimum << " at rot_cam [" << m.optimum_rot_cam_deg.x() << " "
               << m.optimum_rot_cam_deg.y() << " " << m.optimum_rot_cam_deg.z() << "] deg ("
               << m.optimum_to_reference_deg << " from reference, " << m.optimum_to_refined_deg
               << " from refined; " << m.points << " ground points)";
        else if (options.markings)
          *log << " | markings: no score at the reference (" << m.ground_points
               << " ground points, " << m.points << " in the image, or no intensity contrast)";
      }
      if (row.has_compare)
        *log << std::setprecision(3) << " | compare: refined to it " << row.rot_to_compare_deg
             << " deg / " << row.disp_to_compare_px << " px, it to reference "
             << row.compare_rot_to_reference_deg << " deg / " << row.compare_disp_to_reference_px
             << " px";
      *log << "\n";
      log->flush();
    }
    rows.push_back(row);
  }
  return rows;
}

}  // namespace limner
