#include "engine/pipeline/report.h"

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "engine/core/check.h"
#include "engine/io/atomic_file.h"

namespace limner {
namespace {

nlohmann::json PoseJson(const Rigid3d& pose) {
  const auto m = pose.ToRowMajor();
  return nlohmann::json(std::vector<double>(m.begin(), m.end()));
}

// What the refinement saw and decided, so a rejected one can be diagnosed.
nlohmann::json AlignmentJson(const AlignResult& a) {
  nlohmann::json j = {{"status", a.refined ? "refined" : "coarse"},
                      {"method", AlignMethodName(a.method)},
                      {"reason", a.reason},
                      {"reprojection_error_px", a.reprojection_error_px},
                      {"score_before", a.score_before},
                      {"score_after", a.score_after},
                      {"nid_before", a.nid_before},
                      {"nid_after", a.nid_after},
                      {"edge_points", a.edge_points},
                      {"depth_edge_points", a.depth_edge_points},
                      {"intensity_edge_points", a.intensity_edge_points},
                      {"image_edge_pixels", a.image_edge_pixels},
                      {"inlier_fraction", a.inlier_fraction},
                      {"condition", a.condition},
                      {"time_ms",
                       {{"total", a.time_ms},
                        {"edges", a.time_edges_ms},
                        {"search", a.time_search_ms},
                        {"refine", a.time_refine_ms},
                        {"nid", a.time_nid_ms}}}};
  if (a.road_tried) {
    // The road-structure fallback (engine/align/road_structure.h).
    const RoadStructureResult& q = a.road;
    j["road"] = {{"accepted", q.accepted},
                 {"reason", q.reason},
                 {"score_start", q.score_start},
                 {"score", q.score},
                 {"distinct_basin_score", q.runner_up},
                 {"paint_ncc", q.paint_ncc},
                 {"pole_z", q.pole_z},
                 {"roll_image_deg", q.roll_image_deg},
                 {"roll_pose_deg", q.roll_pose_deg},
                 {"ground_points", q.ground_points},
                 {"pole_points", q.pole_points},
                 {"vertical_segments", q.vertical_segments},
                 {"evaluations", q.evaluations},
                 {"time_ms", q.time_ms}};
  }
  return j;
}

// What the joint photometric step saw and decided for one image.
nlohmann::json JointJson(const JointImageOutcome& o) {
  return {{"joined", o.joined},
          {"accepted", o.accepted},
          {"reason", o.reason},
          {"shared_points", o.shared_points},
          {"neighbours", o.neighbours},
          {"residual_before", o.residual_before},
          {"residual_after", o.residual_after},
          {"correlation", o.correlation},
          {"moved_deg", o.moved_deg},
          {"moved_m", o.moved_m},
          {"moved_px", o.moved_px}};
}

nlohmann::json ExactPose(const Rigid3d& pose) {
  const Eigen::Quaterniond& q = pose.rotation;
  const Eigen::Vector3d& t = pose.translation;
  return {{"q", {q.x(), q.y(), q.z(), q.w()}}, {"t", {t.x(), t.y(), t.z()}}};
}

// No renormalization: the pose must come back bit for bit.
Rigid3d PoseFromExact(const nlohmann::json& j) {
  const auto q = j.at("q").get<std::vector<double>>();
  const auto t = j.at("t").get<std::vector<double>>();
  LIMNER_CHECK(q.size() == 4 && t.size() == 3, "pose needs q[4] and t[3]");
  Rigid3d pose;
  pose.rotation = Eigen::Quaterniond(q[3], q[0], q[1], q[2]);
  pose.translation = Eigen::Vector3d(t[0], t[1], t[2]);
  return pose;
}

}  // namespace

std::string ImageResultToJson(const ImageResult& r) {
  const AlignResult& a = r.alignment;
  nlohmann::json j = {{"name", r.name},
                      {"camera", r.camera},
                      {"status", ImageStatusName(r.status)},
                      {"message", r.message},
                      {"refine_attempted", r.refine_attempted},
                      {"world_from_camera", ExactPose(r.world_from_camera)},
                      {"world_from_camera_coarse", ExactPose(r.world_from_camera_coarse)},
                      {"reprojection_error_px", r.reprojection_error_px},
                      {"scene_points", r.scene_points},
                      {"candidates", r.candidates},
                      {"time_ms", r.time_ms}};
  // The report's diagnostics plus what a job result needs to round-trip.
  nlohmann::json aj = AlignmentJson(a);
  aj["world_from_camera"] = ExactPose(a.world_from_camera);
  aj["seeds_tried"] = a.seeds_tried;
  aj["nid_samples"] = a.nid_samples;
  aj["nid_evaluations"] = a.nid_evaluations;
  j["alignment"] = std::move(aj);
  if (r.joint_attempted) {
    nlohmann::json jj = JointJson(r.joint);
    jj["world_from_camera"] = ExactPose(r.joint.world_from_camera);
    j["joint"] = std::move(jj);
  }
  return j.dump();
}

ImageResult ImageResultFromJson(const std::string& text, const std::string& source) {
  ImageResult r;
  try {
    const nlohmann::json j = nlohmann::json::parse(text);
    r.name = j.at("name").get<std::string>();
    r.camera = j.at("camera").get<std::string>();
    r.status = ParseImageStatus(j.at("status").get<std::string>());
    r.message = j.at("message").get<std::string>();
    r.refine_attempted = j.at("refine_attempted").get<bool>();
    r.world_from_camera = PoseFromExact(j.at("world_from_camera"));
    r.world_from_camera_coarse = PoseFromExact(j.at("world_from_camera_coarse"));
    r.reprojection_error_px = j.at("reprojection_error_px").get<double>();
    r.scene_points = j.at("scene_points").get<size_t>();
    r.candidates = j.at("candidates").get<size_t>();
    r.time_ms = j.at("time_ms").get<double>();
    const nlohmann::json& aj = j.at("alignment");
    AlignResult& a = r.alignment;
    a.world_from_camera = PoseFromExact(aj.at("world_from_camera"));
    a.refined = aj.at("status").get<std::string>() == "refined";
    a.reason = aj.at("reason").get<std::string>();
    // Reports from before the road fallback refined by edges only.
    a.method = ParseAlignMethod(aj.value("method", a.refined ? "edges" : ""));
    if (aj.contains("road")) {
      const nlohmann::json& q = aj.at("road");
      a.road_tried = true;
      a.road.accepted = q.at("accepted").get<bool>();
      a.road.reason = q.at("reason").get<std::string>();
      a.road.score_start = q.at("score_start").get<double>();
      a.road.score = q.at("score").get<double>();
      a.road.runner_up = q.at("distinct_basin_score").get<double>();
      a.road.paint_ncc = q.at("paint_ncc").get<double>();
      a.road.pole_z = q.at("pole_z").get<double>();
      a.road.roll_image_deg = q.at("roll_image_deg").get<double>();
      a.road.roll_pose_deg = q.at("roll_pose_deg").get<double>();
      a.road.ground_points = q.at("ground_points").get<int>();
      a.road.pole_points = q.at("pole_points").get<int>();
      a.road.vertical_segments = q.at("vertical_segments").get<int>();
      a.road.evaluations = q.value("evaluations", 0);
      // Accepted, the fallback's pose is the alignment's; refused, the start's.
      a.road.world_from_camera = a.world_from_camera;
      a.road.time_ms = q.at("time_ms").get<double>();
    }
    a.reprojection_error_px = aj.at("reprojection_error_px").get<double>();
    a.score_before = aj.at("score_before").get<double>();
    a.score_after = aj.at("score_after").get<double>();
    a.edge_points = aj.at("edge_points").get<int>();
    a.depth_edge_points = aj.at("depth_edge_points").get<int>();
    a.intensity_edge_points = aj.at("intensity_edge_points").get<int>();
    a.image_edge_pixels = aj.at("image_edge_pixels").get<int>();
    a.inlier_fraction = aj.at("inlier_fraction").get<double>();
    a.condition = aj.at("condition").get<double>();
    a.seeds_tried = aj.at("seeds_tried").get<int>();
    a.nid_before = aj.at("nid_before").get<double>();
    a.nid_after = aj.at("nid_after").get<double>();
    a.nid_samples = aj.at("nid_samples").get<int>();
    a.nid_evaluations = aj.at("nid_evaluations").get<int>();
    const nlohmann::json& times = aj.at("time_ms");
    a.time_ms = times.at("total").get<double>();
    a.time_edges_ms = times.at("edges").get<double>();
    a.time_search_ms = times.at("search").get<double>();
    a.time_refine_ms = times.at("refine").get<double>();
    a.time_nid_ms = times.at("nid").get<double>();
    // Absent in results from before the joint stage.
    if (j.contains("joint")) {
      const nlohmann::json& jj = j.at("joint");
      JointImageOutcome& o = r.joint;
      r.joint_attempted = true;
      o.joined = jj.at("joined").get<bool>();
      o.accepted = jj.at("accepted").get<bool>();
      o.reason = jj.at("reason").get<std::string>();
      o.shared_points = jj.at("shared_points").get<int>();
      o.neighbours = jj.at("neighbours").get<int>();
      o.residual_before = jj.at("residual_before").get<double>();
      o.residual_after = jj.at("residual_after").get<double>();
      o.correlation = jj.value("correlation", 0.0);  // absent in the first joint results
      o.moved_deg = jj.at("moved_deg").get<double>();
      o.moved_m = jj.at("moved_m").get<double>();
      o.moved_px = jj.at("moved_px").get<double>();
      o.world_from_camera = PoseFromExact(jj.at("world_from_camera"));
    }
  } catch (const nlohmann::json::exception& e) {
    LIMNER_THROW(source << ": bad image result: " << e.what());
  }
  return r;
}

std::string ReportToJson(const ColorizeResult& result) {
  nlohmann::json images = nlohmann::json::array();
  for (const ImageResult& r : result.images) {
    nlohmann::json j = {{"name", r.name},
                        {"camera", r.camera},
                        {"status", ImageStatusName(r.status)},
                        {"T_world_camera", PoseJson(r.world_from_camera)},
                        {"T_world_camera_coarse", PoseJson(r.world_from_camera_coarse)},
                        {"reprojection_error_px", r.reprojection_error_px},
                        {"points_colored", r.points_colored},
                        {"scene_points", r.scene_points},
                        {"candidates", r.candidates},
                        {"exposure_gain", r.exposure_gain},
                        {"time_ms", r.time_ms}};
    if (!r.message.empty()) j["message"] = r.message;
    if (r.refine_attempted) j["alignment"] = AlignmentJson(r.alignment);
    if (r.joint_attempted) j["joint"] = JointJson(r.joint);
    images.push_back(std::move(j));
  }
  nlohmann::json report = {{"images", std::move(images)},
                           {"points", result.points},
                           {"colored", result.merged.colored},
                           {"merge", MergeModeName(result.merge)},
                           {"score_normalizers",
                            {{"incidence95_deg", result.normalizers.incidence95_deg},
                             {"range95_m", result.normalizers.range95_m},
                             {"reprojection95_px", result.normalizers.reprojection95_px}}},
                           {"timings_ms",
                            {{"normals", result.normals_ms},
                             {"images", result.images_ms},
                             {"joint", result.joint_ms},
                             {"merge", result.merge_ms}}}};
  return report.dump(2) + "\n";
}

void WriteReport(const std::string& path, const ColorizeResult& result) {
  WriteFileAtomically(path, ReportToJson(result));
}

std::vector<ReportImage> ReadReportImages(const std::string& path) {
  std::ifstream in(path);
  LIMNER_CHECK(in.good(), path << ": cannot open report");
  nlohmann::json j;
  try {
    in >> j;
  } catch (const nlohmann::json::exception& e) {
    LIMNER_THROW(path << ": not valid JSON: " << e.what());
  }
  LIMNER_CHECK(j.contains("images") && j["images"].is_array(), path << ": field 'images' missing");
  std::vector<ReportImage> out;
  for (size_t i = 0; i < j["images"].size(); ++i) {
    const auto& im = j["images"][i];
    ReportImage r;
    try {
      r.name = im.at("name").get<std::string>();
      r.status = im.value("status", "");
      r.reprojection_error_px = im.value("reprojection_error_px", 0.0);
      const auto m = im.at("T_world_camera").get<std::vector<double>>();
      LIMNER_CHECK(m.size() == 16, path << ": images[" << i << "].T_world_camera needs 16 numbers");
      Eigen::Matrix4d M;
      for (int k = 0; k < 16; ++k) M(k / 4, k % 4) = m[k];
      r.world_from_camera = Rigid3d::FromMatrix(M);
    } catch (const nlohmann::json::exception& e) {
      LIMNER_THROW(path << ": images[" << i << "]: " << e.what());
    }
    out.push_back(std::move(r));
  }
  return out;
}

}  // namespace limner
