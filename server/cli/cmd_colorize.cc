// limner colorize BUNDLE --out colored.ply [--report report.json] ...
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <memory>

#include "engine/core/bundle.h"
#include "engine/core/check.h"
#include "engine/core/ply_io.h"
#include "engine/core/point_reader.h"
#include "engine/pipeline.h"
#include "engine/report.h"
#include "server/cli/commands.h"

namespace limner::cli {
namespace {

struct ColorizeArgs {
  std::string bundle;
  std::string out;
  std::string report;
  std::string merge = "reliability";
  std::string data_dir;
  bool no_refine = false;
  bool no_exposure = false;
  bool quiet = false;
  ColorizeOptions options;
};

void RunColorize(const ColorizeArgs& args) {
  LIMNER_CHECK(args.data_dir.empty(),
               "--data: the tile store is not in this build yet; run without --data (in memory)");
  ColorizeOptions options = args.options;
  options.merge = ParseMergeMode(args.merge);
  options.refine = !args.no_refine;
  options.exposure.enabled = !args.no_exposure;
  options.progress = !args.quiet;
  options.Validate();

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
  cmd->add_option("--threads", args->options.threads, "worker threads (default: all cores)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--data", args->data_dir, "tile store directory (default: in memory)");
  cmd->add_option("--max-range", args->options.scene.max_range_m, "scene range limit in metres");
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
  cmd->callback([args] { RunColorize(*args); });
}

}  // namespace limner::cli
