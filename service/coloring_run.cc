#include "service/coloring_run.h"

#include <sys/stat.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <mutex>
#include <sstream>

#include "engine/core/check.h"
#include "engine/core/clock.h"
#include "engine/core/parallel.h"
#include "engine/pipeline/report.h"
#include "storage/candidate_spill.h"

namespace limner::service {
// The service layer is built on the tile store's types.
using namespace storage;  // NOLINT(build/namespaces)
namespace fs = std::filesystem;

namespace {

// The solve runs on several threads, whose sums land in a different order
// from run to run: a rerun's pose agrees with the spilled one to ~1e-12,
// not bit for bit. Within a micro-degree and a micrometre it is the same
// pose, and the spill (with its pose) is kept.
bool SamePose(const Rigid3d& a, const Rigid3d& b) {
  return a.rotation.angularDistance(b.rotation) < 1e-6 * M_PI / 180 &&
         (a.translation - b.translation).norm() < 1e-6;
}

}  // namespace

ColoringRun::ColoringRun(StoreColorizer* colorizer, std::string run_dir,
                         std::vector<BundleImage> images, std::map<std::string, Camera> cameras)
    : colorizer_(colorizer),
      run_dir_(std::move(run_dir)),
      images_(std::move(images)),
      cameras_(std::move(cameras)) {
  LIMNER_CHECK(colorizer_ != nullptr, "ColoringRun: no store colorizer");
  std::error_code ec;
  fs::create_directories(run_dir_, ec);
  LIMNER_CHECK(!ec, run_dir_ << ": cannot create the run directory: " << ec.message());
}

std::string ColoringRun::SpillPath(size_t index) const {
  return run_dir_ + "/img-" + std::to_string(index) + ".cand";
}

std::string ColoringRun::JointSpillPath(size_t index) const {
  return run_dir_ + "/joint-" + std::to_string(index) + ".cand";
}

ImageResult ColoringRun::RunImage(size_t index) const {
  const BundleImage& entry = images_.at(index);
  auto camera = cameras_.find(entry.camera);
  LIMNER_CHECK(camera != cameras_.end(), "unknown camera '" << entry.camera << "'");
  // Streamed: a job holds one image strip's candidates, not the image's
  // (a fifth of a 100 M-point map).
  CandidateSpillWriter writer(SpillPath(index));
  const ImageResult result = colorizer_->RunImage(entry, camera->second, index, writer.sink());
  writer.Commit(result);
  return result;
}

std::optional<ImageResult> ColoringRun::SpilledImage(size_t index) const {
  std::error_code ec;
  if (!fs::exists(SpillPath(index), ec)) return std::nullopt;
  ImageResult result;
  ReadCandidateSpill(SpillPath(index), &result, nullptr);
  return result;
}

std::vector<ImageResult> ColoringRun::RunImages(int threads, const ImageDoneFn& done) {
  const Stopwatch clock;
  std::vector<ImageResult> results(images_.size());
  std::mutex done_mutex;
  ParallelFor(
      images_.size(), threads,
      [&](size_t begin, size_t end) {
        for (size_t i = begin; i < end; ++i) {
          std::optional<ImageResult> spilled = SpilledImage(i);
          results[i] = spilled ? std::move(*spilled) : RunImage(i);
          std::lock_guard<std::mutex> lock(done_mutex);
          if (done) done(i, results[i], spilled.has_value());
        }
      },
      1);
  images_wall_ms_ = clock.ms();
  return results;
}

RunSummary ColoringRun::Finish(std::vector<ImageResult>* images, const RunOutputs& outputs,
                               int threads, const JointDoneFn& joint_done) {
  LIMNER_CHECK(images->size() == images_.size(),
               "run finish: " << images->size() << " results for " << images_.size() << " images");
  RunSummary summary;
  summary.joint = RunJointStep(images, threads);
  if (joint_done) joint_done(summary.joint);
  std::vector<char> moved(images_.size(), 0);
  for (size_t i : summary.joint.stage.moved) moved[i] = 1;
  summary.coloring = colorizer_->Finish(images, SpillFileLoader([this, moved](size_t i) {
                                          return moved[i] ? JointSpillPath(i) : SpillPath(i);
                                        }));
  summary.coloring.joint_ms = summary.joint.ms;
  if (images_wall_ms_ > 0) summary.coloring.images_ms = images_wall_ms_;
  if (!outputs.colored_ply.empty()) colorizer_->WriteColoredPly(outputs.colored_ply);
  if (!outputs.report_json.empty())
    WriteReport(outputs.report_json, ToReportResult(*images, summary.coloring));
  return summary;
}

JointStepSummary ColoringRun::RunJointStep(std::vector<ImageResult>* images, int threads) const {
  const Stopwatch clock;
  JointStepSummary out;
  ColorizeOptions options = colorizer_->options();
  options.threads = threads;
  out.stage = RunJointStage(
      images_, cameras_,
      [this](size_t i, const std::function<void(const CandidateList&)>& consume) {
        CandidateSpillReader reader(SpillPath(i));
        CandidateList chunk;
        while (reader.ReadChunk(size_t{1} << 20, &chunk)) consume(chunk);
      },
      options, images);
  std::vector<char> moved(images_.size(), 0);
  for (size_t i : out.stage.moved) moved[i] = 1;
  std::error_code ec;
  for (size_t i = 0; i < images_.size(); ++i)
    if (!moved[i]) fs::remove(JointSpillPath(i), ec);  // stale from an earlier solve
  RecolorMovedImages(out.stage.moved, threads, images, &out);
  out.ms = clock.ms();
  return out;
}

void ColoringRun::RecolorMovedImages(const std::vector<size_t>& moved, int threads,
                                     std::vector<ImageResult>* images,
                                     JointStepSummary* summary) const {
  std::vector<char> reused(moved.size(), 0);
  ParallelFor(
      moved.size(), threads,
      [&](size_t begin, size_t end) {
        for (size_t k = begin; k < end; ++k) {
          const size_t i = moved[k];
          ImageResult& r = (*images)[i];
          if (ReuseJointSpill(i, &r)) {
            reused[k] = 1;
            continue;
          }
          const BundleImage& entry = images_[i];
          CandidateSpillWriter writer(JointSpillPath(i));
          r = colorizer_->RecolorImage(entry, cameras_.at(entry.camera), i, r, writer.sink());
          writer.Commit(r);
        }
      },
      1);
  for (char r : reused) summary->reused += r;
  summary->recolored = moved.size() - summary->reused;
}

bool ColoringRun::ReuseJointSpill(size_t index, ImageResult* result) const {
  std::error_code ec;
  if (!fs::exists(JointSpillPath(index), ec)) return false;
  // One that cannot be read (another version's, damaged) is simply colored
  // again.
  ImageResult done;
  try {
    ReadCandidateSpill(JointSpillPath(index), &done, nullptr);
  } catch (const std::exception&) {
    return false;
  }
  if (!SamePose(done.world_from_camera, result->world_from_camera)) return false;
  *result = done;
  return true;
}

namespace {

// Bumped when an image job's output changes for the same input.
constexpr char kJobFormat[] = "limner-image-job-1";

uint64_t Fnv1a(const std::string& s, uint64_t h = 1469598103934665603ull) {
  for (unsigned char c : s) h = (h ^ c) * 1099511628211ull;
  return h;
}

std::string FileIdentity(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) return path + " missing";
  std::ostringstream s;
  s << path << " " << st.st_size << " " << st.st_mtim.tv_sec << "." << st.st_mtim.tv_nsec;
  return s.str();
}

std::string FileContent(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

}  // namespace

std::string ResumeKey(const Bundle& bundle, const ColorizeOptions& o) {
  std::ostringstream s;
  s.precision(17);
  s << kJobFormat << "\n" << FileIdentity(bundle.map_path) << "\n";
  std::error_code ec;
  for (const std::string& dir : {bundle.dir, bundle.dir + "/cameras"})
    for (const auto& e : fs::directory_iterator(dir, ec))
      if (e.path().extension() == ".yaml") s << e.path().string() << FileContent(e.path()) << "\n";
  for (const BundleImage& im : bundle.images) {
    const Rigid3d& p = im.world_from_camera_coarse;
    s << im.name << " " << FileIdentity(im.path) << " " << im.camera << " " << p.rotation.x() << " "
      << p.rotation.y() << " " << p.rotation.z() << " " << p.rotation.w() << " "
      << p.translation.transpose() << "\n";
  }
  s << "refine " << o.refine << " prior " << o.prior_reprojection_px << " rejected "
    << o.rejected_reprojection_px << " align_margin " << o.align_frustum_margin_px << " scene "
    << o.scene.min_range_m << " " << o.scene.max_range_m << " " << o.scene.frustum_margin_px
    << " neighbors " << o.normals.neighbors << " max_scene " << o.max_scene_points << "\n";
  char hex[17];
  std::snprintf(hex, sizeof(hex), "%016llx", static_cast<unsigned long long>(Fnv1a(s.str())));
  return hex;
}

}  // namespace limner::service
