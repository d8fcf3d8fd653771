// Stage 3 for one image: project its scene through the lens model, decide
// visibility with a z-buffer, sample colors bilinearly and emit one color
// candidate per visible point.
#pragma once

#include <cstddef>
#include <cstdint>

#include "engine/color/candidate.h"
#include "engine/color/scene.h"
#include "engine/color/visibility.h"
#include "engine/core/camera.h"
#include "engine/core/image_view.h"
#include "engine/core/rigid3.h"

namespace limner {

struct ImageColorizerOptions {
  VisibilityOptions visibility;
  void Validate() const { visibility.Validate(); }
};

struct ImageColorizeStats {
  size_t scene_points = 0;
  size_t projected = 0;  // inside the image
  size_t occluded = 0;
  size_t at_edge = 0;
  size_t near_border = 0;
  size_t candidates = 0;
};

// Appends candidates to `out`. The reprojection error (px) of this image's
// pose is stored in each candidate for the reliability score.
void ColorizeImage(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                   const ImageView& image, uint16_t image_index, float reprojection_px,
                   const ImageColorizerOptions& options, CandidateList* out,
                   ImageColorizeStats* stats = nullptr);

// Projects scene points into the image (used by colorization and alignment).
// With `splat_into`, each kept point is also splatted into that z-buffer
// while its values are still in registers, saving a pass over the arrays.
void ProjectScene(const Scene& scene, const Camera& camera, const Rigid3d& world_from_camera,
                  const VisibilityOptions& options, ProjectedPoints* projected,
                  DepthBuffer* splat_into = nullptr);

}  // namespace limner
