// The joint photometric stage on a small synthetic bundle: images whose own
// alignment was rejected (kept coarse, several degrees off) are aligned by the
// colors of the refined images they overlap; an image of something else is
// refused; the refined images hold.
#include "engine/pipeline/joint_stage.h"

#include <gtest/gtest.h>

#include <cstring>
#include <map>
#include <set>

#include "engine/core/check.h"
#include "engine/io/bundle.h"
#include "engine/io/point_reader.h"
#include "engine/io/pose_io.h"
#include "engine/pipeline/pipeline.h"
#include "engine/pipeline/report.h"
#include "tests/support/small_synth.h"
#include "tests/support/temp_dir.h"

namespace limner {
namespace {

using limner::testing::TempDir;

class JointStage : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir();
    limner::testing::WriteSmallSynthBundle(dir_->path() + "/bundle", 400'000, 12, 30);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static TempDir* dir_;
};
TempDir* JointStage::dir_ = nullptr;

// The state the image jobs leave behind: every image colored at its pose,
// the `lone` ones kept coarse at the reference moved by `rotvec` / `shift`,
// the others refined at the reference.
struct FirstPass {
  Bundle bundle;
  PointCloud map;
  std::map<std::string, Rigid3d> reference;
  std::vector<ImageResult> results;
  std::vector<CandidateList> candidates;
};

void RunFirstPass(const std::string& dir, const std::set<size_t>& lone,
                  const Eigen::Vector3d& rotvec, const Eigen::Vector3d& shift,
                  const ColorizeOptions& options, FirstPass* pass) {
  pass->bundle = LoadBundle(dir);
  pass->map = ReadMap(pass->bundle.map_path);
  for (const NamedPose& p : ReadImagePoses(dir + "/ground_truth/reference_poses.txt"))
    pass->reference[p.name] = p.pose;
  const PreparedSession session = PrepareSession(pass->map, options);
  const InMemorySceneSource scenes(session.geometry, &pass->map.intensity);
  const size_t n = pass->bundle.images.size();
  pass->results.resize(n);
  pass->candidates.resize(n);
  for (size_t i = 0; i < n; ++i) {
    const BundleImage& entry = pass->bundle.images[i];
    ImageResult r;
    r.name = entry.name;
    r.camera = entry.camera;
    r.world_from_camera_coarse = entry.world_from_camera_coarse;
    const Rigid3d& gt = pass->reference.at(entry.name);
    if (lone.count(i)) {
      r.world_from_camera = PerturbCameraPose(gt, rotvec, shift);
      r.status = ImageStatus::kCoarse;
      r.message = "too few edges";
      r.reprojection_error_px = options.rejected_reprojection_px;
    } else {
      r.world_from_camera = gt;
      r.status = ImageStatus::kRefined;
      r.reprojection_error_px = 1.0;
    }
    CandidateList& list = pass->candidates[i];
    pass->results[i] = RecolorImageJob(
        scenes, entry, pass->bundle.cameras.at(entry.camera), i, options, r,
        [&](CandidateList* run) { list.insert(list.end(), run->begin(), run->end()); });
  }
}

JointStageResult RunStage(FirstPass* pass, const ColorizeOptions& options) {
  return RunJointStage(
      pass->bundle.images, pass->bundle.cameras,
      [&](size_t i, const std::function<void(const CandidateList&)>& consume) {
        consume(pass->candidates[i]);
      },
      options, &pass->results);
}

double RotationErrorDeg(const FirstPass& pass, size_t i) {
  return RotationDistanceDeg(pass.results[i].world_from_camera.rotation,
                             pass.reference.at(pass.bundle.images[i].name).rotation);
}

bool SamePose(const Rigid3d& a, const Rigid3d& b) {
  return std::memcmp(a.rotation.coeffs().data(), b.rotation.coeffs().data(), 32) == 0 &&
         std::memcmp(a.translation.data(), b.translation.data(), 24) == 0;
}

// The two lone frames end near the reference, the refined ones keep their
// poses bit for bit.
void ExpectLoneFramesAligned(const FirstPass& pass, const std::vector<ImageResult>& before,
                             const std::set<size_t>& lone, const JointStageResult& stage,
                             const ColorizeOptions& options) {
  ASSERT_TRUE(stage.ran) << stage.skipped;
  EXPECT_EQ(std::set<size_t>(stage.moved.begin(), stage.moved.end()), lone);
  int holding = 0;
  for (size_t i = 0; i < pass.results.size(); ++i) {
    const ImageResult& r = pass.results[i];
    if (lone.count(i)) {
      ASSERT_TRUE(r.joint_attempted) << i;
      const double rot = RotationErrorDeg(pass, i);
      const double trans = (r.world_from_camera.translation -
                            pass.reference.at(pass.bundle.images[i].name).translation)
                               .norm();
      std::printf(
          "joint: image %zu from 4.0 deg to %.3f deg, %.3f m (moved %.2f deg %.3f m); residual "
          "%.2f -> %.2f, correlation %.3f; %d batches of <= %zu images\n",
          i, rot, trans, r.joint.moved_deg, r.joint.moved_m, r.joint.residual_before,
          r.joint.residual_after, r.joint.correlation, stage.batches, stage.max_batch_images);
      EXPECT_TRUE(r.joint.accepted) << i << ": " << r.joint.reason;
      EXPECT_EQ(r.status, ImageStatus::kRefined);
      EXPECT_NE(r.message.find("joint photometric"), std::string::npos) << r.message;
      // Measured 0.01-0.11 deg and <= 1.4 cm (synthetic street, 4 deg starts).
      EXPECT_LT(rot, 0.15) << i;
      EXPECT_LT(trans, 0.03) << i;
      EXPECT_LT(r.joint.residual_after, 0.8 * r.joint.residual_before) << i;
      EXPECT_GT(r.joint.correlation, 0.8) << i;
      EXPECT_GT(r.joint.neighbours, 0);
      // Reliable as the images it was aligned to, not as a rejected one.
      EXPECT_LT(r.reprojection_error_px, options.rejected_reprojection_px);
    } else {
      // A refined frame takes part only as a neighbour of a moving one.
      holding += r.joint_attempted;
      EXPECT_FALSE(r.joint_attempted && r.joint.accepted) << i;
      EXPECT_TRUE(SamePose(r.world_from_camera, before[i].world_from_camera)) << i;
      EXPECT_EQ(r.status, ImageStatus::kRefined);
    }
  }
  EXPECT_GE(holding, 2);
}

// 4 degrees and 15 cm: past where the images' colors overlap at all.
const Eigen::Vector3d kLoneRotvec = Eigen::Vector3d(0.6, -0.64, 0.48) * (4 * M_PI / 180);
const Eigen::Vector3d kLoneShift(0.1, 0.05, -0.1);

TEST_F(JointStage, AlignsImagesKeptCoarseToTheirRefinedNeighbours) {
  ColorizeOptions options;
  options.threads = 2;
  FirstPass pass;
  const std::set<size_t> lone = {3, 7};
  RunFirstPass(dir_->path() + "/bundle", lone, kLoneRotvec, kLoneShift, options, &pass);
  const std::vector<ImageResult> before = pass.results;
  for (size_t i : lone) ASSERT_GT(RotationErrorDeg(pass, i), 3.9);

  const JointStageResult stage = RunStage(&pass, options);
  EXPECT_EQ(stage.batches, 1);
  // Only the lone frames and the frames they overlap are read.
  EXPECT_LT(stage.max_batch_images, pass.results.size());
  ExpectLoneFramesAligned(pass, before, lone, stage, options);
  // The outcome survives a job result's JSON round trip (the spill files).
  const ImageResult back = ImageResultFromJson(ImageResultToJson(pass.results[3]), "test");
  ASSERT_TRUE(back.joint_attempted);
  EXPECT_EQ(back.joint.accepted, pass.results[3].joint.accepted);
  EXPECT_EQ(back.joint.residual_after, pass.results[3].joint.residual_after);
  EXPECT_TRUE(SamePose(back.joint.world_from_camera, pass.results[3].joint.world_from_camera));
}

// A session larger than the image cap is solved in batches, each holding at
// most joint_max_images grays, to the same result.
TEST_F(JointStage, SolvesInBatchesUnderTheImageCap) {
  ColorizeOptions options;
  options.threads = 2;
  options.joint_max_images = 5;
  FirstPass pass;
  const std::set<size_t> lone = {3, 7};
  RunFirstPass(dir_->path() + "/bundle", lone, kLoneRotvec, kLoneShift, options, &pass);
  const std::vector<ImageResult> before = pass.results;
  const JointStageResult stage = RunStage(&pass, options);
  EXPECT_GE(stage.batches, 2);
  EXPECT_LE(stage.max_batch_images, 5u);
  ExpectLoneFramesAligned(pass, before, lone, stage, options);
}

// Runs the stage with the `lone` frames kept coarse and at most `cap`
// images per solve; prints and checks that each lone frame ends refined
// within max_deg.
JointStageResult RunCappedAndExpectPlaced(const std::string& dir, const std::set<size_t>& lone,
                                          int cap, double max_deg, const char* label,
                                          FirstPass* pass) {
  ColorizeOptions options;
  options.threads = 2;
  options.joint_max_images = cap;
  RunFirstPass(dir, lone, kLoneRotvec, kLoneShift, options, pass);
  const JointStageResult stage = RunStage(pass, options);
  EXPECT_TRUE(stage.ran) << stage.skipped;
  std::printf("joint %s: %d batches of <= %zu images over %d sweeps\n", label, stage.batches,
              stage.max_batch_images, stage.sweeps);
  for (size_t i : lone) {
    const ImageResult& r = pass->results[i];
    std::printf("joint %s: image %zu %s, %.3f deg, %d neighbours: %s\n", label, i,
                ImageStatusName(r.status), RotationErrorDeg(*pass, i), r.joint.neighbours,
                r.joint.reason.c_str());
    EXPECT_EQ(r.status, ImageStatus::kRefined) << i << ": " << r.joint.reason;
    EXPECT_LT(RotationErrorDeg(*pass, i), max_deg) << i;
  }
  EXPECT_LE(stage.max_batch_images, static_cast<size_t>(cap));
  return stage;
}

// Three neighbouring frames kept coarse, solved in batches too small to
// hold them together: each is placed against the refined frames of its own
// batch, never against a coarse one of another.
TEST_F(JointStage, PlacesNeighbouringCoarseFramesInSeparateBatches) {
  FirstPass pass;
  const JointStageResult stage =
      RunCappedAndExpectPlaced(dir_->path() + "/bundle", {5, 7, 9}, 4, 0.15, "chain", &pass);
  EXPECT_GE(stage.batches, 2);
}

// Frame 11 overlaps one refined frame (3) and frame 9, kept coarse too; in
// batches of 3 images they are solved apart, and 11, refused with a single
// neighbour, is tried again in the next sweep, once 9 is placed.
TEST_F(JointStage, RetriesAFrameOnceANeighbourIsPlaced) {
  FirstPass pass;
  // Measured 0.21 deg each: both see the street through few frames (9
  // shares 20 sampled points with 7); without the retry 11 stays 4 deg off.
  const JointStageResult stage =
      RunCappedAndExpectPlaced(dir_->path() + "/bundle", {9, 11}, 3, 0.3, "retry", &pass);
  EXPECT_GE(stage.sweeps, 2);
}

TEST_F(JointStage, RefusesAnImageOfSomethingElse) {
  ColorizeOptions options;
  options.threads = 2;
  FirstPass pass;
  RunFirstPass(dir_->path() + "/bundle", {5}, Eigen::Vector3d(0, 0.02, 0), Eigen::Vector3d::Zero(),
               options, &pass);
  // Image 5's file shows another stretch of the street than its pose says.
  pass.bundle.images[5].path = pass.bundle.images[11].path;
  const Rigid3d start = pass.results[5].world_from_camera;
  const JointStageResult stage = RunStage(&pass, options);
  ASSERT_TRUE(stage.ran) << stage.skipped;
  EXPECT_TRUE(stage.moved.empty());
  const ImageResult& r = pass.results[5];
  std::printf("joint: an image of something else: %s (correlation %.3f)\n", r.joint.reason.c_str(),
              r.joint.correlation);
  EXPECT_FALSE(r.joint.accepted);
  EXPECT_NE(r.joint.reason.find("correlates"), std::string::npos) << r.joint.reason;
  EXPECT_EQ(r.status, ImageStatus::kCoarse);
  EXPECT_TRUE(SamePose(r.world_from_camera, start));
}

TEST_F(JointStage, SkipsWhenEveryImageWasRefined) {
  ColorizeOptions options;
  FirstPass pass;
  RunFirstPass(dir_->path() + "/bundle", {}, Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(),
               options, &pass);
  const JointStageResult stage = RunStage(&pass, options);
  EXPECT_FALSE(stage.ran);
  EXPECT_NE(stage.skipped.find("every image"), std::string::npos) << stage.skipped;
  for (const ImageResult& r : pass.results) EXPECT_FALSE(r.joint_attempted);
}

TEST(JointPhotometricOptions, ValidateNamesTheBadOption) {
  JointPhotometricOptions o;
  o.levels = 9;
  try {
    o.Validate();
    FAIL() << "levels 9 accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("levels"), std::string::npos) << e.what();
  }
  o = JointPhotometricOptions();
  o.max_residual_ratio = 0;
  EXPECT_THROW(o.Validate(), Error);
}

}  // namespace
}  // namespace limner
