// The engine's joint photometric stage (engine/joint_stage.h) over a run's
// spill files, for `limner colorize` and the daemon's merge job alike:
// candidates come from the image jobs' spills (spill_of(i)), and each image
// the stage moves is recolored into its own spill (joint_spill_of(i)); the
// image jobs' spills are never rewritten, so a rerun after a kill solves
// from the same input. A recolored spill whose recorded pose is the one the
// solve gives again (within 1e-6 deg and m) is kept, with that pose.
#pragma once

#include <functional>
#include <map>
#include <string>
#include <vector>

#include "engine/pipeline/joint_stage.h"
#include "service/coloring_session.h"

namespace limner::storage {

struct StoreJointStage {
  JointStageResult stage;
  size_t recolored = 0, reused = 0;  // moved images colored now / kept from before
  double ms = 0;                     // solve and recoloring
  // The spill Finish should load for image i: the joint one if it moved.
  std::function<std::string(size_t)> spill_for_finish;
};

// images: one result per entry (failed ones FailedImageResult, no spill);
// updated in place. Recolors on `threads` workers.
StoreJointStage RunJointStageOnStore(const ColoringSession& session,
                                     const std::vector<BundleImage>& entries,
                                     const std::map<std::string, Camera>& cameras,
                                     const std::function<std::string(size_t)>& spill_of,
                                     const std::function<std::string(size_t)>& joint_spill_of,
                                     int threads, std::vector<ImageResult>* images);

}  // namespace limner::storage
