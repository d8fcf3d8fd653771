// report.json (SPEC "Report"): per image status, poses, error, counts, time.
#pragma once

#include <string>
#include <vector>

#include "engine/pipeline.h"

namespace limner {

std::string ReportToJson(const ColorizeResult& result);
void WriteReport(const std::string& path, const ColorizeResult& result);

struct ReportImage {
  std::string name;
  std::string status;
  Rigid3d world_from_camera;
  double reprojection_error_px = 0;
};
// Reads back the per-image part; throws naming the file and the field.
std::vector<ReportImage> ReadReportImages(const std::string& path);

}  // namespace limner
