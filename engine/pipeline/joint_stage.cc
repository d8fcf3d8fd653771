#include "engine/pipeline/joint_stage.h"

#include <algorithm>
#include <cmath>
#include <opencv2/imgcodecs.hpp>

#include "engine/color/scene.h"
#include "engine/core/check.h"
#include "engine/core/parallel.h"
#include "engine/core/stats.h"
#include "engine/pipeline/image_file.h"

namespace limner {
namespace {

// An image its own alignment placed precisely enough to hold its pose and
// lend its colors. The road-structure fallback's poses are refined but held
// translation and are good to a few tenths of a degree: they move, and lend
// nothing, like the coarse ones.
bool HoldsItsPose(const ImageResult& r) {
  return r.status == ImageStatus::kRefined && r.alignment.method != AlignMethod::kRoad;
}

// A sampled point's position, recovered from a candidate's pixel and range
// at the pose that produced it (that pose projected the map point there, so
// the position is the map's, whatever the pose's error).
struct PointPosition {
  uint32_t point;
  Eigen::Vector3d position;
};

// The shared points of the session: each point seen by two or more images,
// one of them moving, with the images that see it (sorted by point, then
// image; obs[begin[p] .. begin[p + 1]) are point p's).
struct SharedPoints {
  std::vector<Eigen::Vector3d> position;
  std::vector<uint32_t> begin;
  std::vector<uint32_t> image;  // session image index of each observation
  size_t size() const { return position.size(); }
};

// A solve's images: the moving ones and the images they share points with,
// at most the stage's image cap (every image's gray is held during a solve).
struct Batch {
  std::vector<size_t> moving;
  std::vector<size_t> images;  // sorted, moving ones included
};

// Greedy in session order (neighbouring images are usually near in it), so
// a batch's moving images share most of their neighbours; at most
// max_moving of them per batch. A moving image
// whose neighbours alone pass the cap keeps those it shares most points with.
std::vector<Batch> MakeBatches(const std::vector<size_t>& moving,
                               const std::vector<std::vector<std::pair<size_t, int>>>& neighbours,
                               size_t cap, size_t max_moving) {
  std::vector<Batch> batches;
  Batch current;
  for (size_t k = 0; k < moving.size(); ++k) {
    std::vector<std::pair<size_t, int>> nb = neighbours[k];
    std::sort(nb.begin(), nb.end(), [](const auto& a, const auto& b) {
      return a.second != b.second ? a.second > b.second : a.first < b.first;
    });
    if (nb.size() + 1 > cap) nb.resize(cap - 1);
    std::vector<size_t> own = {moving[k]};
    for (const auto& [image, count] : nb) own.push_back(image);
    std::sort(own.begin(), own.end());
    std::vector<size_t> merged;
    std::set_union(current.images.begin(), current.images.end(), own.begin(), own.end(),
                   std::back_inserter(merged));
    if (!current.moving.empty() && (merged.size() > cap || current.moving.size() >= max_moving)) {
      batches.push_back(std::move(current));
      current = Batch();
      merged = own;
    }
    current.moving.push_back(moving[k]);
    current.images = std::move(merged);
  }
  if (!current.moving.empty()) batches.push_back(std::move(current));
  return batches;
}

// One run of the stage, a method per step:
//   SelectMoving (who takes part, who moves) -> CollectSharedPoints ->
//   MapCoObservers -> sweeps of batches (SolveBatch, ApplyBatch) -> moved.
class JointStep {
 public:
  JointStep(const std::vector<BundleImage>& entries, const std::map<std::string, Camera>& cameras,
            const CandidateStream& candidates, const ColorizeOptions& options,
            std::vector<ImageResult>* results)
      : entries_(entries),
        cameras_(cameras),
        candidates_(candidates),
        options_(options),
        jo_(options.joint),
        results_(*results) {}

  JointStageResult Run();

 private:
  bool SelectMoving();
  void CollectSharedPoints();
  void MapCoObservers();
  std::vector<size_t> Sweep(const std::vector<size_t>& pending);
  void SolveBatch(const Batch& batch, std::vector<char>* accepted_now);
  void ApplyBatch(const std::vector<size_t>& global, const JointResult& solved, int id,
                  std::vector<char>* accepted_now);
  bool Lends(size_t i) const { return !all_move_ && (accepted_[i] || HoldsItsPose(results_[i])); }
  bool SampledCandidate(const Candidate& c) const {
    return c.flags == 0 && SampledPoint(c.point ^ 0x5bd1e995u, fraction_);
  }

  const std::vector<BundleImage>& entries_;
  const std::map<std::string, Camera>& cameras_;
  const CandidateStream& candidates_;
  const ColorizeOptions& options_;
  const JointPhotometricOptions& jo_;
  std::vector<ImageResult>& results_;
  JointStageResult stage_;
  std::vector<size_t> taking_;  // images with candidates
  std::vector<size_t> moving_;
  std::vector<char> is_moving_;
  bool all_move_ = false;
  size_t cap_ = 0;
  double fraction_ = 1;
  SharedPoints shared_;
  std::vector<int> slot_;  // moving image -> its index in moving_, else -1
  std::vector<std::vector<uint32_t>> points_of_;
  std::vector<std::map<size_t, int>> co_observers_;
  JointPhotometricOptions solve_options_;
  std::vector<char> accepted_;
  std::vector<int> point_stamp_;
  std::vector<int> batch_of_;
  int batch_id_ = 0;
};

JointStageResult JointStep::Run() {
  if (!SelectMoving()) return stage_;
  CollectSharedPoints();
  MapCoObservers();
  solve_options_ = jo_;
  solve_options_.threads = ResolveThreads(options_.threads);
  solve_options_.move_refined = all_move_;
  // Which images lend their colors: those refined on their own (unless
  // every image moves) and, in later batches, those the step placed.
  accepted_.assign(results_.size(), 0);
  point_stamp_.assign(shared_.size(), -1);
  batch_of_.assign(results_.size(), -1);
  // Sweeps: an image accepted in one batch holds in the batches after it; a
  // moving image refused before a neighbour in another batch was accepted
  // is tried again in the next sweep (as the solver's rounds do within one).
  std::vector<size_t> pending = moving_;
  for (int sweep = 0; sweep < std::max(1, jo_.rounds) && !pending.empty(); ++sweep)
    pending = Sweep(pending);
  for (size_t i : taking_)
    if (accepted_[i]) stage_.moved.push_back(i);
  return stage_;
}

// Who takes part (images with candidates) and who moves; false (with the
// reason in stage_.skipped) when the step does not run.
bool JointStep::SelectMoving() {
  std::vector<double> counts;
  for (size_t i = 0; i < results_.size(); ++i) {
    const ImageResult& r = results_[i];
    if (r.status == ImageStatus::kFailed || r.candidates == 0) continue;
    taking_.push_back(i);
    counts.push_back(static_cast<double>(r.candidates));
  }
  if (!options_.refine || !jo_.enabled) {
    stage_.skipped = "disabled";
    return false;
  }
  if (taking_.size() < 2) {
    stage_.skipped = "fewer than two images with candidates";
    return false;
  }
  size_t refined = 0;
  for (size_t i : taking_) refined += HoldsItsPose(results_[i]);
  if (refined == taking_.size() && !jo_.move_refined) {
    stage_.skipped = "every image was refined by its own alignment";
    return false;
  }
  // Every image moves with every other in one solve, which cannot be split:
  // asked for, or when too few images were refined on their own to trust
  // them (and the session fits in one solve).
  cap_ = static_cast<size_t>(options_.joint_max_images);
  const bool few_refined = static_cast<double>(refined) <
                           jo_.hold_refined_fraction * static_cast<double>(taking_.size());
  all_move_ = jo_.move_refined || (few_refined && taking_.size() <= cap_);
  if (all_move_ && taking_.size() > cap_) {
    stage_.skipped = std::to_string(taking_.size()) + " images move together, more than " +
                     "joint_max_images (" + std::to_string(cap_) + ")";
    return false;
  }
  stage_.all_moved = all_move_;
  is_moving_.assign(results_.size(), 0);
  for (size_t i : taking_)
    if (all_move_ || !HoldsItsPose(results_[i])) is_moving_[i] = 1, moving_.push_back(i);
  // A hash sample of the points, the same for every image, about
  // samples_per_image of the median image's candidates.
  fraction_ = std::min(
      1.0, static_cast<double>(jo_.samples_per_image) / std::max(1.0, UpperMedian(counts)));
  return true;
}

// Candidates at depth edges or the border are left out (their color is the
// least certain). Only the points a moving image samples say anything about
// a moving pose: the moving images' candidates give them (and their
// positions), then the other images' candidates say who else sees them.
void JointStep::CollectSharedPoints() {
  std::vector<PointPosition> wanted;
  std::vector<std::pair<uint32_t, uint32_t>> seen;  // (point, image)
  for (size_t i : moving_) {
    const Camera& camera = cameras_.at(entries_[i].camera);
    const Rigid3d& pose = results_[i].world_from_camera;
    candidates_(i, [&](const CandidateList& chunk) {
      for (const Candidate& c : chunk) {
        if (!SampledCandidate(c)) continue;
        const Eigen::Vector3d ray = camera.PixelToRay(Eigen::Vector2d(c.u, c.v)).normalized();
        wanted.push_back({c.point, pose * (ray * static_cast<double>(c.range_m))});
        seen.emplace_back(c.point, static_cast<uint32_t>(i));
      }
    });
  }
  auto by_point = [](const PointPosition& a, const PointPosition& b) { return a.point < b.point; };
  std::stable_sort(wanted.begin(), wanted.end(), by_point);
  wanted.erase(std::unique(wanted.begin(), wanted.end(),
                           [](const PointPosition& a, const PointPosition& b) {
                             return a.point == b.point;
                           }),
               wanted.end());
  for (size_t i : taking_) {
    if (is_moving_[i]) continue;
    candidates_(i, [&](const CandidateList& chunk) {
      for (const Candidate& c : chunk)
        if (SampledCandidate(c) &&
            std::binary_search(wanted.begin(), wanted.end(), PointPosition{c.point, {}}, by_point))
          seen.emplace_back(c.point, static_cast<uint32_t>(i));
    });
  }
  std::sort(seen.begin(), seen.end());
  seen.erase(std::unique(seen.begin(), seen.end()), seen.end());
  size_t w = 0;
  for (size_t b = 0; b < seen.size();) {
    size_t e = b;
    while (e < seen.size() && seen[e].first == seen[b].first) ++e;
    while (wanted[w].point < seen[b].first) ++w;  // every point seen has a position
    if (e - b >= 2) {
      shared_.begin.push_back(static_cast<uint32_t>(shared_.image.size()));
      shared_.position.push_back(wanted[w].position);
      for (size_t k = b; k < e; ++k) shared_.image.push_back(seen[k].second);
    }
    b = e;
  }
  shared_.begin.push_back(static_cast<uint32_t>(shared_.image.size()));
}

// For each moving image: its shared points, and every image it shares
// points with, with how many.
void JointStep::MapCoObservers() {
  slot_.assign(results_.size(), -1);
  for (size_t k = 0; k < moving_.size(); ++k) slot_[moving_[k]] = static_cast<int>(k);
  points_of_.resize(moving_.size());
  co_observers_.resize(moving_.size());
  for (size_t p = 0; p < shared_.size(); ++p)
    for (uint32_t a = shared_.begin[p]; a < shared_.begin[p + 1]; ++a) {
      const int k = slot_[shared_.image[a]];
      if (k < 0) continue;
      points_of_[k].push_back(static_cast<uint32_t>(p));
      for (uint32_t b = shared_.begin[p]; b < shared_.begin[p + 1]; ++b)
        if (b != a) ++co_observers_[k][shared_.image[b]];
    }
}

// One sweep over the pending images; returns those to retry: refused (or
// not yet anchored) images one of whose neighbours was accepted in another
// batch of this sweep.
std::vector<size_t> JointStep::Sweep(const std::vector<size_t>& pending) {
  // A moving image is fitted to the images lending colors, never to another
  // moving one (with all_move, to every image it overlaps).
  std::vector<size_t> batched;
  std::vector<std::vector<std::pair<size_t, int>>> anchors;
  for (size_t i : pending) {
    std::vector<std::pair<size_t, int>> a;
    for (const auto& [j, count] : co_observers_[slot_[i]])
      if (all_move_ || Lends(j)) a.emplace_back(j, count);
    if (a.empty()) {
      // Nothing to align to (yet): its gray is not read.
      ImageResult& r = results_[i];
      r.joint_attempted = true;
      r.joint = JointImageOutcome();
      r.joint.reason = "shares no sampled point with an image that lends its colors";
      continue;
    }
    batched.push_back(i);
    anchors.push_back(std::move(a));
  }
  std::vector<char> accepted_now(results_.size(), 0);
  ++stage_.sweeps;
  // (Few moving images per solve: measured on a 160-image street with 16
  // frames left dark, one solve moving all 16 placed 1, batches of <= 40
  // images (1-2 moving each) placed 11, all within 0.11 deg.)
  const size_t max_moving =
      all_move_ ? moving_.size() : static_cast<size_t>(options_.joint_max_moving);
  for (const Batch& batch : MakeBatches(batched, anchors, cap_, max_moving))
    SolveBatch(batch, &accepted_now);
  std::vector<size_t> retry;
  if (all_move_) return retry;
  for (size_t i : pending) {
    if (accepted_[i]) continue;
    bool fresh = false;
    for (const auto& [j, count] : co_observers_[slot_[i]])
      fresh |= accepted_now[j] && (batch_of_[i] < 0 || batch_of_[j] != batch_of_[i]);
    if (fresh) retry.push_back(i);
  }
  return retry;
}

// One solve: the batch's moving images and the lending images they share
// points with (their grays read now), the points its moving images see.
void JointStep::SolveBatch(const Batch& batch, std::vector<char>* accepted_now) {
  const int id = batch_id_++;
  std::vector<int> local(results_.size(), -1);
  std::vector<size_t> global;
  for (size_t i : batch.moving) batch_of_[i] = id;
  for (size_t i : batch.images) {
    if (batch_of_[i] != id && !Lends(i)) continue;
    local[i] = static_cast<int>(global.size());
    global.push_back(i);
  }
  std::vector<JointImage> images(global.size());
  std::vector<cv::Mat> grays(global.size());
  for (size_t l = 0; l < global.size(); ++l) {
    const size_t i = global[l];
    const ImageResult& r = results_[i];
    images[l].camera = &cameras_.at(entries_[i].camera);
    images[l].world_from_camera = r.world_from_camera;
    images[l].refined = batch_of_[i] != id || (all_move_ && HoldsItsPose(r));
    grays[l] = DecodeImageFile(entries_[i].path, cv::IMREAD_GRAYSCALE);
    LIMNER_CHECK(!grays[l].empty(),
                 entries_[i].path << ": cannot decode image for the joint stage");
    images[l].gray = ImageView{grays[l].data, grays[l].cols, grays[l].rows, grays[l].step};
  }
  // The batch's points: those its moving images see, each once.
  std::vector<Eigen::Vector3d> points;
  std::vector<JointObservation> observations;
  for (size_t i : batch.moving)
    for (uint32_t p : points_of_[slot_[i]]) {
      if (point_stamp_[p] == id) continue;
      point_stamp_[p] = id;
      const uint32_t index = static_cast<uint32_t>(points.size());
      size_t kept = 0;
      for (uint32_t a = shared_.begin[p]; a < shared_.begin[p + 1]; ++a)
        if (local[shared_.image[a]] >= 0)
          observations.push_back({index, static_cast<uint16_t>(local[shared_.image[a]])}), ++kept;
      if (kept >= 2)
        points.push_back(shared_.position[p]);
      else
        observations.resize(observations.size() - kept);
    }
  const JointResult solved = SolveJointPhotometric(images, points, observations, solve_options_);
  stage_.ran = true;
  ++stage_.batches;
  stage_.max_batch_images = std::max(stage_.max_batch_images, global.size());
  stage_.points += solved.points;
  stage_.observations += solved.observations;
  stage_.rounds = std::max(stage_.rounds, solved.rounds);
  stage_.iterations += solved.iterations;
  ApplyBatch(global, solved, id, accepted_now);
}

// The solve's outcomes into the results. A coarse image the step aligned is
// as reliable as the refined images it was aligned to: it takes their
// median reprojection error.
void JointStep::ApplyBatch(const std::vector<size_t>& global, const JointResult& solved, int id,
                           std::vector<char>* accepted_now) {
  std::vector<double> refined_px;
  for (size_t l = 0; l < global.size(); ++l)
    if (HoldsItsPose(results_[global[l]]) && solved.images[l].joined)
      refined_px.push_back(results_[global[l]].reprojection_error_px);
  const double neighbours_px =
      refined_px.empty() ? options_.prior_reprojection_px : UpperMedian(refined_px);
  for (size_t l = 0; l < global.size(); ++l) {
    const size_t i = global[l];
    ImageResult& r = results_[i];
    const JointImageOutcome& outcome = solved.images[l];
    if (batch_of_[i] != id) {
      // A lending image lends to several batches: report the one it shared
      // most points in.
      if (!r.joint_attempted || outcome.shared_points > r.joint.shared_points) r.joint = outcome;
      r.joint_attempted = true;
      continue;
    }
    r.joint_attempted = true;
    r.joint = outcome;
    if (!outcome.accepted) continue;
    r.world_from_camera = outcome.world_from_camera;
    if (!HoldsItsPose(r)) {
      const std::string own =
          r.status == ImageStatus::kRefined ? "placed by the road fallback" : r.message;
      r.status = ImageStatus::kRefined;
      r.message = "aligned by the joint photometric step (own alignment: " + own + ")";
      r.reprojection_error_px = neighbours_px;
    }
    accepted_[i] = (*accepted_now)[i] = 1;
  }
}

}  // namespace

JointStageResult RunJointStage(const std::vector<BundleImage>& entries,
                               const std::map<std::string, Camera>& cameras,
                               const CandidateStream& candidates, const ColorizeOptions& options,
                               std::vector<ImageResult>* results) {
  LIMNER_CHECK(entries.size() == results->size(), "joint stage: " << entries.size()
                                                                  << " images but "
                                                                  << results->size() << " results");
  return JointStep(entries, cameras, candidates, options, results).Run();
}

}  // namespace limner
