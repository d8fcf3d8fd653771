// report.json (SPEC "Report"): per image status, poses, error, counts, time.
#pragma once

#include <string>
#include <vector>

#include "engine/pipeline/pipeline.h"

namespace limner {

std::string ReportToJson(const ColorizeResult& result);
void WriteReport(const std::string& path, const ColorizeResult& result);

struct ReportImage {
  std::string name;
  std::string status;
  Rigid3d world_from_camera;
  double reprojection_error_px = 0;
};
// One image's result as JSON and back, exactly (poses bit for bit), so the
// daemon can store each image job's outcome and build the same report later.
std::string ImageResultToJson(const ImageResult& result);
ImageResult ImageResultFromJson(const std::string& text, const std::string& source);

// Reads back the per-image part; throws naming the file and the field.
std::vector<ReportImage> ReadReportImages(const std::string& path);

}  // namespace limner
