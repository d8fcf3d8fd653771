#include "service/joint_stage_store.h"

#include <chrono>
#include <cmath>
#include <filesystem>
#include <memory>

#include "engine/core/parallel.h"
#include "storage/candidate_spill.h"

namespace limner::storage {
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

StoreJointStage RunJointStageOnStore(const ColoringSession& session,
                                     const std::vector<BundleImage>& entries,
                                     const std::map<std::string, Camera>& cameras,
                                     const std::function<std::string(size_t)>& spill_of,
                                     const std::function<std::string(size_t)>& joint_spill_of,
                                     int threads, std::vector<ImageResult>* images) {
  const auto t0 = std::chrono::steady_clock::now();
  StoreJointStage out;
  ColorizeOptions options = session.options();
  options.threads = threads;
  out.stage = RunJointStage(
      entries, cameras,
      [&](size_t i, const std::function<void(const CandidateList&)>& consume) {
        CandidateSpillReader reader(spill_of(i));
        CandidateList chunk;
        while (reader.ReadChunk(size_t{1} << 20, &chunk)) consume(chunk);
      },
      options, images);
  std::vector<char> moved(entries.size(), 0);
  for (size_t i : out.stage.moved) moved[i] = 1;
  std::error_code ec;
  for (size_t i = 0; i < entries.size(); ++i)
    if (!moved[i]) std::filesystem::remove(joint_spill_of(i), ec);  // stale from an earlier solve

  std::vector<char> reused(out.stage.moved.size(), 0);
  ParallelFor(
      out.stage.moved.size(), threads,
      [&](size_t begin, size_t end) {
        for (size_t k = begin; k < end; ++k) {
          const size_t i = out.stage.moved[k];
          ImageResult& r = (*images)[i];
          const std::string path = joint_spill_of(i);
          if (std::filesystem::exists(path, ec)) {
            // One that cannot be read (another version's, damaged) is
            // simply colored again.
            ImageResult done;
            bool readable = true;
            try {
              ReadCandidateSpill(path, &done, nullptr);
            } catch (const std::exception&) {
              readable = false;
            }
            if (readable && SamePose(done.world_from_camera, r.world_from_camera)) {
              r = done;
              reused[k] = 1;
              continue;
            }
          }
          const BundleImage& entry = entries[i];
          CandidateSpillWriter writer(path);
          r = session.RecolorImage(entry, cameras.at(entry.camera), i, r, writer.sink());
          writer.Commit(r);
        }
      },
      1);
  for (char r : reused) out.reused += r;
  out.recolored = out.stage.moved.size() - out.reused;
  auto moved_ptr = std::make_shared<std::vector<char>>(std::move(moved));
  out.spill_for_finish = [moved_ptr, spill_of, joint_spill_of](size_t i) {
    return (*moved_ptr)[i] ? joint_spill_of(i) : spill_of(i);
  };
  out.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return out;
}

}  // namespace limner::storage
