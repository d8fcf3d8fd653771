// limner colorize BUNDLE --out colored.ply [--report report.json] [--data DIR]
//   [--cache-mb N] ...
// Always runs through the tile store, as the one coloring run the daemon
// drives too (service/coloring_run.h): in DIR, or in a temporary store removed at exit.
// With --data, a rerun after a kill resumes: the map is not ingested again,
// normals go on where they stopped, and image jobs whose results were
// spilled to DIR/runs/<key>/img-K.cand are not recomputed (the key hashes
// the bundle and every option that changes an image job's result).

#include <CLI/CLI.hpp>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <memory>

#include "engine/core/check.h"
#include "engine/core/clock.h"
#include "engine/io/bundle.h"
#include "engine/io/ply_io.h"
#include "engine/io/point_reader.h"
#include "engine/pipeline/pipeline.h"
#include "engine/pipeline/report.h"
#include "server/cli/commands.h"
#include "service/coloring_run.h"
#include "service/store_colorizer.h"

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

ColorizeOptions OptionsFromArgs(const ColorizeArgs& args) {
  ColorizeOptions options = args.options;
  options.merge = ParseMergeMode(args.merge);
  options.refine = !args.no_refine;
  options.joint.enabled = !args.no_joint;
  options.joint.move_refined = args.joint_all;
  options.exposure.enabled = !args.no_exposure;
  options.progress = !args.quiet;
  options.Validate();
  LIMNER_CHECK(args.cache_mb >= 16, "--cache-mb must be >= 16, got " << args.cache_mb);
  return options;
}

// stderr progress, one line per event, unless --quiet.
class Progress {
 public:
  explicit Progress(bool on) : on_(on) {}
  void Say(const std::string& line) const {
    if (on_) std::fprintf(stderr, "%s\n", line.c_str());
  }
  void ImageDone(size_t done, size_t total, const ImageResult& r, bool resumed) const {
    Say("colorize: image " + std::to_string(done) + "/" + std::to_string(total) + " " + r.name +
        ": " + ImageStatusName(r.status) +
        (r.alignment.method == AlignMethod::kRoad ? " (road fallback)" : "") + ", " +
        std::to_string(r.candidates) + " candidates" + (resumed ? " (resumed)" : ""));
  }
  void JointStep(const service::JointStepSummary& joint) const {
    const JointStageResult& st = joint.stage;
    if (!st.ran) {
      Say("colorize: joint photometric step skipped: " + st.skipped);
      return;
    }
    Say("colorize: joint photometric step: " + std::to_string(st.points) + " shared points, " +
        std::to_string(st.moved.size()) + " images moved (" + std::to_string(joint.recolored) +
        " recolored, " + std::to_string(joint.reused) + " resumed) in " +
        std::to_string(static_cast<int>(joint.ms / 1000)) + " s, " +
        (st.all_moved ? "every image moving, " : "") + std::to_string(st.batches) +
        " batch(es) of <= " + std::to_string(st.max_batch_images) + " images, " +
        std::to_string(st.rounds) + " rounds, " + std::to_string(st.iterations) +
        " solver iterations");
  }

 private:
  bool on_;
};

// The pipeline, as `main` of PotreeConverter reads: store -> image jobs ->
// joint step and merge -> colored.ply and report.json.
void RunColorize(const ColorizeArgs& args) {
  const ColorizeOptions options = OptionsFromArgs(args);
  if (args.in_memory) {
    LIMNER_CHECK(args.data_dir.empty(), "--in-memory and --data exclude each other");
    RunInMemory(args, options);
    return;
  }
  const Progress progress(options.progress);
  const Stopwatch total;
  const Bundle bundle = LoadBundle(args.bundle);
  LIMNER_CHECK(bundle.images.size() < 65535, "at most 65534 images per session");
  std::unique_ptr<TemporaryStore> temporary;
  std::string store_dir = args.data_dir;
  if (store_dir.empty()) {
    temporary = std::make_unique<TemporaryStore>();
    store_dir = temporary->dir();
  }

  progress.Say("colorize: reading " + bundle.map_path);
  service::PrepareStoreOptions prepare;
  prepare.ingest.progress = options.progress;
  prepare.cache_mb = args.cache_mb;
  prepare.threads = options.threads;
  prepare.progress = options.progress;
  const service::PrepareStoreResult prepared =
      service::PrepareColoringStore(bundle.map_path, store_dir, options, prepare);
  service::StoreColorizer colorizer(store_dir, options, args.cache_mb);
  colorizer.set_normals_ms(prepared.normals_seconds * 1000.0);
  service::ColoringRun run(&colorizer, store_dir + "/runs/" + service::ResumeKey(bundle, options),
                           bundle.images, bundle.cameras);

  const Stopwatch images_clock;
  size_t done = 0, resumed = 0;
  std::vector<ImageResult> images =
      run.RunImages(options.threads, [&](size_t, const ImageResult& r, bool was_resumed) {
        resumed += was_resumed;
        progress.ImageDone(++done, run.size(), r, was_resumed);
      });
  const double images_ms = images_clock.ms();
  progress.Say("colorize: " + std::to_string(run.size() - resumed) + " of " +
               std::to_string(run.size()) + " image jobs computed, " + std::to_string(resumed) +
               " resumed (" + std::to_string(static_cast<int>(images_ms / 1000)) + " s)");

  const service::RunSummary summary =
      run.Finish(&images, {args.out, args.report}, options.threads,
                 [&](const service::JointStepSummary& joint) { progress.JointStep(joint); });
  progress.Say("colorize: finished (normalizers, scores, exposure, candidate blocks, merge) in " +
               std::to_string(static_cast<int>(summary.coloring.merge_ms / 1000)) + " s");
  progress.Say("colorize: " + std::to_string(summary.coloring.colored) + " of " +
               std::to_string(summary.coloring.points) + " points colored (" +
               MergeModeName(options.merge) + ")");
  std::printf("colored %llu of %llu points from %zu images in %.1f s -> %s\n",
              static_cast<unsigned long long>(summary.coloring.colored),
              static_cast<unsigned long long>(summary.coloring.points), images.size(),
              total.seconds(), args.out.c_str());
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
