#include "engine/joint_stage.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgcodecs.hpp>

#include "engine/core/check.h"
#include "engine/parallel.h"
#include "engine/scene.h"

namespace limner {
namespace {

// One sampled (point, image) pair and the point's position, recovered from
// the candidate's pixel and range at the pose that produced it (that pose
// projected the map point there, so the position is the map's, whatever the
// pose's error).
struct SampledObservation {
  uint32_t point;
  uint16_t image;
  Eigen::Vector3d position;
};

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

}  // namespace

JointStageResult RunJointStage(const std::vector<BundleImage>& entries,
                               const std::map<std::string, Camera>& cameras,
                               const CandidateStream& candidates, const ColorizeOptions& options,
                               std::vector<ImageResult>* results) {
  LIMNER_CHECK(entries.size() == results->size(), "joint stage: " << entries.size()
                                                                  << " images but "
                                                                  << results->size() << " results");
  JointStageResult stage;
  const JointPhotometricOptions& jo = options.joint;
  std::vector<size_t> taking;  // images with candidates
  std::vector<double> counts;
  for (size_t i = 0; i < results->size(); ++i) {
    const ImageResult& r = (*results)[i];
    if (r.status == "failed" || r.candidates == 0) continue;
    taking.push_back(i);
    counts.push_back(static_cast<double>(r.candidates));
  }
  if (!options.refine || !jo.enabled) {
    stage.skipped = "disabled";
    return stage;
  }
  if (taking.size() < 2) {
    stage.skipped = "fewer than two images with candidates";
    return stage;
  }
  size_t coarse = 0;
  for (size_t i : taking) coarse += (*results)[i].status != "refined";
  if (coarse == 0 && !jo.move_refined) {
    stage.skipped = "every image was refined by its own alignment";
    return stage;
  }
  if (taking.size() > static_cast<size_t>(options.joint_max_images)) {
    // Every image's gray is held during the solve.
    stage.skipped = std::to_string(taking.size()) + " images, more than joint_max_images (" +
                    std::to_string(options.joint_max_images) + ")";
    return stage;
  }

  // A hash sample of the points, the same for every image, about
  // samples_per_image of the median image's candidates; candidates at depth
  // edges or the border are left out (their color is the least certain).
  const double fraction =
      std::min(1.0, static_cast<double>(jo.samples_per_image) / std::max(1.0, Median(counts)));
  std::vector<SampledObservation> sampled;
  for (size_t i : taking) {
    const ImageResult& r = (*results)[i];
    const Camera& camera = cameras.at(entries[i].camera);
    candidates(i, [&](const CandidateList& chunk) {
      for (const Candidate& c : chunk) {
        if (c.flags != 0 || !SampledPoint(c.point ^ 0x5bd1e995u, fraction)) continue;
        const Eigen::Vector3d ray = camera.PixelToRay(Eigen::Vector2d(c.u, c.v)).normalized();
        sampled.push_back({c.point, static_cast<uint16_t>(i),
                           r.world_from_camera * (ray * static_cast<double>(c.range_m))});
      }
    });
  }
  std::sort(sampled.begin(), sampled.end(),
            [](const SampledObservation& a, const SampledObservation& b) {
              return a.point != b.point ? a.point < b.point : a.image < b.image;
            });
  std::vector<Eigen::Vector3d> points;
  std::vector<JointObservation> observations;
  // The images whose gray the solve reads: the moving ones and those they
  // share a point with (a refined image elsewhere on the path is not read).
  std::vector<char> needed(results->size(), jo.move_refined ? 1 : 0);
  for (size_t b = 0; b < sampled.size();) {
    size_t e = b;
    while (e < sampled.size() && sampled[e].point == sampled[b].point) ++e;
    if (e - b >= 2) {
      const uint32_t index = static_cast<uint32_t>(points.size());
      points.push_back(sampled[b].position);
      bool moving = false;
      for (size_t k = b; k < e; ++k) {
        if (k == b || sampled[k].image != sampled[k - 1].image)
          observations.push_back({index, sampled[k].image});
        moving |= (*results)[sampled[k].image].status != "refined";
      }
      if (moving)
        for (size_t k = b; k < e; ++k) needed[sampled[k].image] = 1;
    }
    b = e;
  }
  sampled.clear();
  sampled.shrink_to_fit();

  std::vector<JointImage> images(results->size());
  for (size_t i = 0; i < results->size(); ++i) {
    const ImageResult& r = (*results)[i];
    images[i].camera = &cameras.at(entries[i].camera);
    images[i].world_from_camera = r.world_from_camera;
    images[i].refined = r.status == "refined";
  }
  std::vector<cv::Mat> grays(results->size());
  for (size_t i : taking) {
    if (!needed[i]) continue;
    grays[i] = cv::imread(entries[i].path, cv::IMREAD_GRAYSCALE);
    LIMNER_CHECK(!grays[i].empty(), entries[i].path << ": cannot decode image for the joint stage");
    images[i].gray = ImageView{grays[i].data, grays[i].cols, grays[i].rows, grays[i].step};
  }
  JointPhotometricOptions solve_options = jo;
  solve_options.threads = ResolveThreads(options.threads);
  const JointResult solved = SolveJointPhotometric(images, points, observations, solve_options);
  stage.ran = true;
  stage.points = solved.points;
  stage.observations = solved.observations;
  stage.rounds = solved.rounds;
  stage.iterations = solved.iterations;

  // A coarse image the step aligned is as reliable as the refined images it
  // was aligned to: it takes their median reprojection error.
  std::vector<double> refined_px;
  for (size_t i : taking)
    if ((*results)[i].status == "refined" && solved.images[i].joined)
      refined_px.push_back((*results)[i].reprojection_error_px);
  const double neighbours_px =
      refined_px.empty() ? options.prior_reprojection_px : Median(refined_px);
  for (size_t i : taking) {
    ImageResult& r = (*results)[i];
    r.joint_attempted = true;
    r.joint = solved.images[i];
    if (!r.joint.accepted) continue;
    r.world_from_camera = r.joint.world_from_camera;
    if (r.status != "refined") {
      r.status = "refined";
      r.message = "aligned by the joint photometric step (own alignment: " + r.message + ")";
      r.reprojection_error_px = neighbours_px;
    }
    stage.moved.push_back(i);
  }
  return stage;
}

}  // namespace limner
