// The one coloring run over a tile store, driven by `limner colorize` and by
// the daemon's jobs alike (as COLMAP's controllers are by its CLI and GUI).
// It is the only code that knows a run directory:
//
//   RUN/img-K.cand     image K's job result and candidates (candidate_spill.h)
//   RUN/joint-K.cand   image K recolored after the joint step moved it
//
//   ColoringRun run(&colorizer, RUN, images, cameras);
//   run.RunImage(k)            any thread, any order; spills RUN/img-K.cand
//   run.SpilledImage(k)        what an earlier attempt spilled (resume)
//   run.RunImages(threads)     every image not spilled yet, in parallel
//   run.Finish(&images, out)   joint step -> scores, exposure, merge ->
//                              colored.ply and report.json
//
// Spills are written atomically, so a run killed at any point resumes from
// the image jobs that finished; the joint step reads the image spills and
// never rewrites them, so a rerun solves from the same input.
#pragma once

#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "engine/io/bundle.h"
#include "engine/pipeline/joint_stage.h"
#include "service/store_colorizer.h"

namespace limner::service {

// What a run writes at its end; an empty path is not written.
struct RunOutputs {
  std::string colored_ply;
  std::string report_json;
};

// The joint step as the run ran it.
struct JointStepSummary {
  JointStageResult stage;
  size_t recolored = 0;  // moved images colored now
  size_t reused = 0;     // moved images whose recolored spill was kept from before
  double ms = 0;         // solve and recoloring
};

struct RunSummary {
  JointStepSummary joint;
  ColoringSummary coloring;
};

// Called once the joint step has run (or was skipped), before the merge.
using JointDoneFn = std::function<void(const JointStepSummary& joint)>;
// Called once per image as RunImages finishes or resumes it.
using ImageDoneFn = std::function<void(size_t index, const ImageResult& result, bool resumed)>;

class ColoringRun {
 public:
  // colorizer: the store opened with this run's options; it must outlive the
  // run. run_dir is created when missing.
  ColoringRun(StoreColorizer* colorizer, std::string run_dir, std::vector<BundleImage> images,
              std::map<std::string, Camera> cameras);

  size_t size() const { return images_.size(); }
  const std::string& dir() const { return run_dir_; }
  const BundleImage& image(size_t index) const { return images_.at(index); }

  // Image `index`'s job: alignment and coloring against the store, its
  // candidates streamed into RUN/img-K.cand. Thread-safe. Throws
  // limner::Error like the engine's job (unknown camera, bad image).
  ImageResult RunImage(size_t index) const;
  // The result an earlier RunImage spilled, if any.
  std::optional<ImageResult> SpilledImage(size_t index) const;
  // Every image: spilled ones are read back, the rest run on `threads`
  // workers (one job per worker, each single-threaded).
  // Its wall time becomes the report's images time.
  std::vector<ImageResult> RunImages(int threads, const ImageDoneFn& done);

  // After every image's job (failed ones: FailedImageResult). The joint step
  // (when the options enable it), then the colorizer's Finish and the
  // outputs. Updates *images in place (poses of moved images, gains, counts).
  RunSummary Finish(std::vector<ImageResult>* images, const RunOutputs& outputs, int threads,
                    const JointDoneFn& joint_done = nullptr);

 private:
  std::string SpillPath(size_t index) const;
  std::string JointSpillPath(size_t index) const;
  JointStepSummary RunJointStep(std::vector<ImageResult>* images, int threads) const;
  void RecolorMovedImages(const std::vector<size_t>& moved, int threads,
                          std::vector<ImageResult>* images, JointStepSummary* summary) const;
  bool ReuseJointSpill(size_t index, ImageResult* result) const;

  StoreColorizer* colorizer_;
  std::string run_dir_;
  std::vector<BundleImage> images_;
  std::map<std::string, Camera> cameras_;
  double images_wall_ms_ = 0;  // RunImages' wall time, 0 when it did not run
};

// The resume key of `limner colorize --data DIR`: a hash of everything an
// image job's result depends on (the map file, the cameras, each image's
// file, camera and coarse pose, the per-image options). Scoring, exposure
// and merge options are not in it: Finish always reruns.
std::string ResumeKey(const Bundle& bundle, const ColorizeOptions& options);

}  // namespace limner::service
