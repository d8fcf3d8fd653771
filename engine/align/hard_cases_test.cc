// The hard cases of real rigs (issue 17) on the synthetic street: a 16-beam
// single scan, a 64-beam single scan, a narrow field of view, LiDAR intensity
// uncorrelated with the image, cars that moved between scan and image. Every
// case starts 2 deg / 5 cm off along three directions. The guard's promise is
// asserted everywhere: an image is refined to within 0.2 deg of the truth or
// keeps its start, never worse. Measured (rotation error of the three starts):
//   16 beams    0.08 0.10 0.06 deg (sparse tier + agreement)
//   64 beams    0.03 0.03 0.02
//   narrow FOV  0.04 0.02 0.03 (focal 2400 px on 1280 px: 30 deg)
//   uncorrelated intensity  coarse (0.83 of the edges on image edges < 0.85), 0.07, 0.09
//               (NID ~0.9997: aligned on depth edges only)
//   moving cars 0.07 0.06 0.06 (two cars only in the scan, two only in the image)
// The counts asserted below leave a margin of one start where the figure is close.
#include <gtest/gtest.h>

#include <cmath>
#include <iostream>
#include <string>

#include "engine/align/alignment.h"
#include "engine/synth/synthetic_scene.h"

namespace limner {
namespace {

struct HardCase {
  const char* name;
  SyntheticAlignOptions options;
  double max_refined_deg;  // refined images within this of the truth
};

SyntheticAlignOptions Rig() {
  SyntheticAlignOptions o;
  o.width = 1280, o.height = 1024, o.focal = 1000;
  return o;
}

HardCase Case(const std::string& name) {
  HardCase c{"", Rig(), 0.2};
  if (name == "beams16") {
    c.options.beams = 16;
  } else if (name == "beams64") {
    c.options.beams = 64;
  } else if (name == "narrow_fov") {
    c.options.focal = 2400;  // 30 deg across, as the VLP-16 rig's camera
  } else if (name == "uncorrelated_intensity") {
    c.options.uncorrelated_intensity = true;
  } else if (name == "moving_cars") {
    c.options.moving_cars = 2;
  }
  return c;
}

void CheckCase(const std::string& name, int min_refined) {
  const HardCase c = Case(name);
  const SyntheticAlignScene s = MakeSyntheticAlignScene(c.options);
  const Eigen::Vector3d axes[3] = {{1.2, -1.0, 1.1}, {-0.7, 1.0, 0.4}, {0.3, 0.5, -1.0}};
  int refined = 0;
  for (const Eigen::Vector3d& axis : axes) {
    const Rigid3d start =
        PerturbCameraPose(s.world_from_camera, axis.normalized() * (2.0 * M_PI / 180),
                          Eigen::Vector3d(0.03, -0.03, 0.03));
    const double before = RotationDistanceDeg(start.rotation, s.world_from_camera.rotation);
    const AlignResult r = AlignImage(s.scene, s.camera, start, s.view(), AlignOptions());
    const double after =
        RotationDistanceDeg(r.world_from_camera.rotation, s.world_from_camera.rotation);
    SCOPED_TRACE(name + ": " + (r.refined ? "refined" : "coarse: " + r.reason));
    std::cout << name << ": " << before << " -> " << after << " deg, "
              << (r.refined ? "refined" : "coarse: " + r.reason) << ", " << r.time_ms << " ms\n";
    EXPECT_LE(after, before + 0.05);
    if (r.refined) {
      ++refined;
      EXPECT_LT(after, c.max_refined_deg);
    } else {
      EXPECT_FALSE(r.reason.empty());
      EXPECT_LT(RotationDistanceDeg(r.world_from_camera.rotation, start.rotation), 1e-9);
    }
  }
  EXPECT_GE(refined, min_refined) << name;
}

TEST(AlignmentHardCases, Beams16SingleScan) { CheckCase("beams16", 2); }
TEST(AlignmentHardCases, Beams64SingleScan) { CheckCase("beams64", 3); }
TEST(AlignmentHardCases, NarrowFieldOfView) { CheckCase("narrow_fov", 3); }
TEST(AlignmentHardCases, UncorrelatedIntensity) { CheckCase("uncorrelated_intensity", 1); }
TEST(AlignmentHardCases, MovingCars) { CheckCase("moving_cars", 3); }

}  // namespace
}  // namespace limner
