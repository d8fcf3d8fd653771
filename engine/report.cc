#include "engine/report.h"

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "engine/core/atomic_file.h"
#include "engine/core/check.h"

namespace limner {
namespace {

nlohmann::json PoseJson(const Rigid3d& pose) {
  const auto m = pose.ToRowMajor();
  return nlohmann::json(std::vector<double>(m.begin(), m.end()));
}

// What the refinement saw and decided, so a rejected one can be diagnosed.
nlohmann::json AlignmentJson(const AlignResult& a) {
  return {{"status", a.status},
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
}

}  // namespace

std::string ReportToJson(const ColorizeResult& result) {
  nlohmann::json images = nlohmann::json::array();
  for (const ImageResult& r : result.images) {
    nlohmann::json j = {{"name", r.name},
                        {"camera", r.camera},
                        {"status", r.status},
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
    images.push_back(std::move(j));
  }
  nlohmann::json report = {
      {"images", std::move(images)},
      {"points", result.points},
      {"colored", result.merged.colored},
      {"merge", MergeModeName(result.merge)},
      {"score_normalizers",
       {{"incidence95_deg", result.normalizers.incidence95_deg},
        {"range95_m", result.normalizers.range95_m},
        {"reprojection95_px", result.normalizers.reprojection95_px}}},
      {"timings_ms",
       {{"normals", result.normals_ms}, {"images", result.images_ms}, {"merge", result.merge_ms}}}};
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
