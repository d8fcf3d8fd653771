// limner colorize BUNDLE --out colored.ply [--report report.json] [--data DIR]
//   [--cache-mb N] ...
// Always runs through the tile store (storage/coloring_session.h), the code
// path the daemon runs: in DIR, or in a temporary store removed at exit.
// With --data, a rerun after a kill resumes: the map is not ingested again,
// normals go on where they stopped, and image jobs whose results were
// spilled to DIR/runs/<key>/img-K.cand are not recomputed (the key hashes
// the bundle and every option that changes an image job's result).
#include <sys/stat.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <mutex>
#include <sstream>

#include "engine/core/check.h"
#include "engine/core/parallel.h"
#include "engine/io/bundle.h"
#include "engine/io/ply_io.h"
#include "engine/io/point_reader.h"
#include "engine/pipeline/pipeline.h"
#include "engine/pipeline/report.h"
#include "server/cli/commands.h"
#include "service/coloring_session.h"
#include "service/joint_stage_store.h"
#include "storage/candidate_spill.h"

namespace limner::cli {
namespace {
namespace fs = std::filesystem;

struct ColorizeArgs {
  std::string bundle;
  std::string out;
  std::string report;
  std::string merge = "reliability";
  std::string data_dir;
  size_t cache_mb = 512;
  bool no_refine = false;
  bool no_joint = false;
  bool joint_all = false;
  bool no_exposure = false;
  bool quiet = false;
  bool in_memory = false;
  ColorizeOptions options;
};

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

// What an image job's result depends on: the map, the cameras, each image
// (file, camera, coarse pose) and the options of the per-image stages.
// Scoring, exposure and merge options are not in it: Finish always reruns.
std::string RunKey(const Bundle& bundle, const ColorizeOptions& o) {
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

// A store directory under $TMPDIR removed when the command ends, however it
// ends (a limner::Error unwinds through here too).
class TemporaryStore {
 public:
  TemporaryStore() {
    const char* tmp = std::getenv("TMPDIR");
    std::string pattern = std::string(tmp && *tmp ? tmp : "/tmp") + "/limner-colorize-XXXXXX";
    LIMNER_CHECK(::mkdtemp(pattern.data()) != nullptr,
                 pattern << ": cannot create a temporary store directory");
    dir_ = pattern;
  }
  ~TemporaryStore() {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  const std::string& dir() const { return dir_; }

 private:
  std::string dir_;
};

// The engine's in-memory reference (ColorizeBundle), for tests and
// benchmarks that compare the store path against it.
void RunInMemory(const ColorizeArgs& args, const ColorizeOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  const Bundle bundle = LoadBundle(args.bundle);
  if (options.progress) std::fprintf(stderr, "colorize: reading %s\n", bundle.map_path.c_str());
  const PointCloud map = ReadMap(bundle.map_path);
  const ColorizeResult result = ColorizeBundle(bundle, map, options);
  WriteColoredPly(args.out, ToColoredCloud(map, result.merged));
  if (!args.report.empty()) WriteReport(args.report, result);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("colored %zu of %zu points from %zu images in %.1f s -> %s\n", result.merged.colored,
              result.points, result.images.size(), s, args.out.c_str());
}

void RunColorize(const ColorizeArgs& args) {
  ColorizeOptions options = args.options;
  options.merge = ParseMergeMode(args.merge);
  options.refine = !args.no_refine;
  options.joint.enabled = !args.no_joint;
  options.joint.move_refined = args.joint_all;
  options.exposure.enabled = !args.no_exposure;
  options.progress = !args.quiet;
  options.Validate();
  LIMNER_CHECK(args.cache_mb >= 16, "--cache-mb must be >= 16, got " << args.cache_mb);
  if (args.in_memory) {
    LIMNER_CHECK(args.data_dir.empty(), "--in-memory and --data exclude each other");
    RunInMemory(args, options);
    return;
  }
  auto say = [&](const std::string& line) {
    if (options.progress) std::fprintf(stderr, "%s\n", line.c_str());
  };

  const auto t0 = std::chrono::steady_clock::now();
  const Bundle bundle = LoadBundle(args.bundle);
  LIMNER_CHECK(bundle.images.size() < 65535, "at most 65534 images per session");
  std::unique_ptr<TemporaryStore> temporary;
  std::string store_dir = args.data_dir;
  if (store_dir.empty()) {
    temporary = std::make_unique<TemporaryStore>();
    store_dir = temporary->dir();
  }

  say("colorize: reading " + bundle.map_path);
  storage::PrepareStoreOptions prepare;
  prepare.ingest.progress = options.progress;
  prepare.cache_mb = args.cache_mb;
  prepare.threads = options.threads;
  prepare.progress = options.progress;
  const storage::PrepareStoreResult prepared =
      storage::PrepareColoringStore(bundle.map_path, store_dir, options, prepare);

  storage::ColoringSession session(store_dir, options, args.cache_mb);
  session.set_normals_ms(prepared.normals_seconds * 1000.0);
  const std::string run_dir = store_dir + "/runs/" + RunKey(bundle, options);
  fs::create_directories(run_dir);
  auto spill = [&](size_t i) { return run_dir + "/img-" + std::to_string(i) + ".cand"; };

  const size_t num_images = bundle.images.size();
  std::vector<ImageResult> images(num_images);
  std::vector<char> resumed(num_images, 0);
  for (size_t i = 0; i < num_images; ++i)
    if (fs::exists(spill(i))) {
      storage::ReadCandidateSpill(spill(i), &images[i], nullptr);
      resumed[i] = 1;
    }
  size_t num_resumed = 0;
  for (char r : resumed) num_resumed += r;
  if (num_resumed > 0)
    say("colorize: resuming: " + std::to_string(num_resumed) + " of " + std::to_string(num_images) +
        " image jobs already done in " + run_dir);
  const auto images_t0 = std::chrono::steady_clock::now();
  std::mutex progress_mutex;
  size_t done = 0, computed = 0;
  // One job per image, each single-threaded, jobs in parallel (as
  // ColorizeBundle); each result is spilled before it counts as done.
  ParallelFor(
      num_images, options.threads,
      [&](size_t begin, size_t end) {
        for (size_t i = begin; i < end; ++i) {
          const BundleImage& entry = bundle.images[i];
          if (!resumed[i]) {
            // Streamed: a job holds one image strip's candidates, not the
            // image's (a fifth of a 100 M-point map).
            storage::CandidateSpillWriter writer(spill(i));
            images[i] = session.RunImage(entry, bundle.cameras.at(entry.camera), i, writer.sink());
            writer.Commit(images[i]);
          }
          std::lock_guard<std::mutex> lock(progress_mutex);
          ++done;
          computed += !resumed[i];
          say("colorize: image " + std::to_string(done) + "/" + std::to_string(num_images) + " " +
              entry.name + ": " + ImageStatusName(images[i].status) +
              (images[i].alignment.method == AlignMethod::kRoad ? " (road fallback)" : "") + ", " +
              std::to_string(images[i].candidates) + " candidates" +
              (resumed[i] ? " (resumed)" : ""));
        }
      },
      1);
  const double images_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - images_t0)
          .count();
  say("colorize: " + std::to_string(computed) + " of " + std::to_string(num_images) +
      " image jobs computed, " + std::to_string(num_resumed) + " resumed (" +
      std::to_string(static_cast<int>(images_ms / 1000)) + " s)");

  // Resumable too: the image jobs' spills are its input and stay as they are.
  const storage::StoreJointStage joint = storage::RunJointStageOnStore(
      session, bundle.images, bundle.cameras, spill,
      [&](size_t i) { return run_dir + "/joint-" + std::to_string(i) + ".cand"; }, options.threads,
      &images);
  if (joint.stage.ran)
    say("colorize: joint photometric step: " + std::to_string(joint.stage.points) +
        " shared points, " + std::to_string(joint.stage.moved.size()) + " images moved (" +
        std::to_string(joint.recolored) + " recolored, " + std::to_string(joint.reused) +
        " resumed) in " + std::to_string(static_cast<int>(joint.ms / 1000)) + " s, " +
        (joint.stage.all_moved ? "every image moving, " : "") +
        std::to_string(joint.stage.batches) +
        " batch(es) of <= " + std::to_string(joint.stage.max_batch_images) + " images, " +
        std::to_string(joint.stage.rounds) + " rounds, " + std::to_string(joint.stage.iterations) +
        " solver iterations");
  else
    say("colorize: joint photometric step skipped: " + joint.stage.skipped);

  storage::ColoringSummary summary =
      session.Finish(&images, storage::SpillFileLoader(joint.spill_for_finish));
  summary.images_ms = images_ms;
  summary.joint_ms = joint.ms;
  say("colorize: finished (normalizers, scores, exposure, candidate blocks, merge) in " +
      std::to_string(static_cast<int>(summary.merge_ms / 1000)) + " s");
  say("colorize: " + std::to_string(summary.colored) + " of " + std::to_string(summary.points) +
      " points colored (" + MergeModeName(options.merge) + ")");
  session.WriteColoredPly(args.out);
  if (!args.report.empty()) WriteReport(args.report, storage::ToReportResult(images, summary));
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("colored %llu of %llu points from %zu images in %.1f s -> %s\n",
              static_cast<unsigned long long>(summary.colored),
              static_cast<unsigned long long>(summary.points), images.size(), s, args.out.c_str());
}

}  // namespace

void AddColorizeCommand(CLI::App& app) {
  auto args = std::make_shared<ColorizeArgs>();
  CLI::App* cmd = app.add_subcommand("colorize", "color a session bundle's map from its images");
  cmd->add_option("bundle", args->bundle, "session bundle directory")->required();
  cmd->add_option("--out", args->out, "colored PLY to write")->required();
  cmd->add_option("--report", args->report, "report JSON to write");
  cmd->add_option("--merge", args->merge, "reliability (default), first or mean")
      ->check(CLI::IsMember({"reliability", "first", "mean"}));
  cmd->add_flag("--no-refine", args->no_refine, "keep the coarse poses");
  cmd->add_flag("--no-joint", args->no_joint,
                "skip the joint photometric step across overlapping images");
  cmd->add_flag("--joint-all", args->joint_all,
                "in the joint step, move the images refined on their own too (default: only "
                "the images kept coarse move, against the others' colors)");
  cmd->add_option("--joint-max-images", args->options.joint_max_images,
                  "images whose grays one joint solve holds (default 600, ~6 MB each at "
                  "1920x1200): more are solved in batches")
      ->check(CLI::Range(2, 65535));
  cmd->add_option("--threads", args->options.threads, "worker threads (default: all cores)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--data", args->data_dir,
                  "tile store directory, kept for reruns (default: a temporary one)");
  cmd->add_option("--cache-mb", args->cache_mb, "tile cache bound in MB (default 512)");
  cmd->add_option("--max-range", args->options.scene.max_range_m, "scene range limit in metres");
  cmd->add_option("--max-scene-points", args->options.max_scene_points,
                  "bound on a job's scene: larger alignment scenes are thinned and larger "
                  "coloring scenes go in image strips (0 = no bound)");
  cmd->add_option("--prior-reprojection-px", args->options.prior_reprojection_px,
                  "reprojection error assumed for unrefined images");
  cmd->add_option("--incidence95", args->options.score.incidence95_deg,
                  "override the incidence-angle 95th percentile (degrees)");
  cmd->add_option("--range95", args->options.score.range95_m,
                  "override the range 95th percentile (metres)");
  cmd->add_option("--reprojection95", args->options.score.reprojection95_px,
                  "override the reprojection-error 95th percentile (pixels)");
  cmd->add_flag("--no-exposure", args->no_exposure, "disable exposure compensation");
  cmd->add_flag("--quiet", args->quiet, "no progress on stderr");
  // The reference the store path is tested against; not for users.
  cmd->add_flag("--in-memory", args->in_memory,
                "run the engine's in-memory reference path (tests, benchmarks)")
      ->group("");
  cmd->callback([args] { RunColorize(*args); });
}

}  // namespace limner::cli
