// `limner eval`: metrics of a colored map against the synthetic ground truth.
#pragma once

#include <string>

namespace limner {

struct EvalOptions {
  std::string bundle_dir;
  std::string colored_path;
  std::string report_path;           // empty: evaluate the bundle's coarse poses
  int max_points_per_image = 20000;  // for the reprojection displacement
};

// Returns the metrics as a JSON document (pretty-printed).
std::string EvaluateColoring(const EvalOptions& options);

}  // namespace limner
