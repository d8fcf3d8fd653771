// The session-level joint photometric stage, between the image jobs and the
// merge (align/joint_photometric.h solves it):
//   image jobs (align + color, each alone)
//     -> RunJointStage: samples of the shared points from the jobs'
//        candidates, every image's gray, one joint solve, updated results
//     -> RecolorImageJob for each image the stage moved
//     -> FinishSession / StoreColorizer::Finish.
// The in-memory path and the tile store run it alike; only where the
// candidates come from and where the recolored ones go differ.
#pragma once

#include <functional>
#include <map>
#include <string>
#include <vector>

#include "engine/align/joint_photometric.h"
#include "engine/io/bundle.h"
#include "engine/pipeline/pipeline.h"

namespace limner {

// Streams image i's candidates (any chunking) to `consume`.
using CandidateStream =
    std::function<void(size_t image, const std::function<void(const CandidateList&)>& consume)>;

struct JointStageResult {
  bool ran = false;
  std::string skipped;                  // why it did not run (when !ran)
  std::vector<size_t> moved;            // images whose pose changed: recolor them
  size_t points = 0, observations = 0;  // summed over the solves
  int rounds = 0;                       // most rounds of one solve that accepted an image
  int iterations = 0;                   // Ceres iterations over all solves
  // Solves: each holds the grays of at most ColorizeOptions::joint_max_images
  // images (the moving ones and the images they share points with).
  int batches = 0;
  size_t max_batch_images = 0;
  // Sweeps over the batches: a frame refused before a neighbour of another
  // batch was placed is tried again in the next (up to joint.rounds).
  int sweeps = 0;
  // Every image moved (joint.move_refined, or fewer than
  // joint.hold_refined_fraction of them refined on their own); otherwise the
  // refined images held and the others moved against their colors.
  bool all_moved = false;
};

// Runs the step over results (the image jobs' outcomes, one per entry): the
// images kept coarse move against the refined images they share points with,
// in batches of at most options.joint_max_images images; every image moves,
// in one solve, with `joint.move_refined` or when fewer than
// `joint.hold_refined_fraction` of them were refined on their own (a session
// larger than the cap then still moves only the coarse ones, against the few
// refined; with move_refined it skips the step). Updates each taking part's
// result->joint, and for a moved image its pose, status (a coarse image the step aligned becomes
// "refined") and reprojection error. The moved images' candidates are stale afterwards: recolor
// them with RecolorImageJob.
JointStageResult RunJointStage(const std::vector<BundleImage>& entries,
                               const std::map<std::string, Camera>& cameras,
                               const CandidateStream& candidates, const ColorizeOptions& options,
                               std::vector<ImageResult>* results);

}  // namespace limner
