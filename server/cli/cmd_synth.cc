// limner synth --out DIR [--seed S] [options]
#include <CLI/CLI.hpp>
#include <cstdio>
#include <memory>

#include "engine/synth/synth.h"
#include "server/cli/commands.h"

namespace limner::cli {

void AddSynthCommand(CLI::App& app) {
  auto out = std::make_shared<std::string>();
  auto o = std::make_shared<synth::SynthOptions>();
  auto quiet = std::make_shared<bool>(false);
  CLI::App* cmd =
      app.add_subcommand("synth", "write a synthetic servo-rig bundle with ground truth");
  cmd->add_option("--out", *out, "bundle directory to create")->required();
  cmd->add_option("--seed", o->seed, "random seed");
  cmd->add_option("--points", o->points, "accumulated map points");
  cmd->add_option("--images", o->images, "number of camera images");
  cmd->add_option("--path-length", o->path_length_m, "length of the carrier's path in metres");
  cmd->add_option("--max-rotation-error", o->max_rotation_error_deg,
                  "coarse pose rotation error bound in degrees");
  cmd->add_option("--max-translation-error", o->max_translation_error_m,
                  "coarse pose translation error bound in metres");
  cmd->add_option("--width", o->width, "image width");
  cmd->add_option("--height", o->height, "image height");
  cmd->add_option("--exposure-spread", o->exposure_spread, "per-image gain spread (0.1 = +-10%)");
  cmd->add_option("--noise", o->noise_sigma, "image noise sigma (0-255 units)");
  cmd->add_option("--motion-blur-images", o->motion_blur_images,
                  "images smeared by motion blur (spread evenly; few edges survive)");
  cmd->add_option("--motion-blur-px", o->motion_blur_px, "length of that blur in pixels");
  cmd->add_flag_callback(
      "--no-intensity", [o] { o->intensity = false; },
      "write map.ply without LiDAR intensity (depth edges only for the alignment)");
  cmd->add_option("--underexposed-images", o->underexposed_images,
                  "images left underexposed (spread evenly; little contrast survives)");
  cmd->add_option("--underexposed-gain", o->underexposed_gain,
                  "the gain of those images (default 0.15)");
  cmd->add_option("--range-noise", o->range_noise_m, "LiDAR range noise sigma in metres");
  cmd->add_option("--densify", o->densify,
                  "samples per LiDAR return, jittered over the beam footprint (fast big maps)");
  cmd->add_option("--threads", o->threads, "worker threads (default: all cores)");
  cmd->add_flag("--quiet", *quiet, "no progress on stderr");
  cmd->callback([out, o, quiet] {
    synth::SynthOptions options = *o;
    options.progress = !*quiet;
    options.Validate();
    const synth::SynthSummary s = synth::WriteSynthBundle(*out, options);
    std::printf("wrote %s: %llu points, %d images in %.1f s\n", out->c_str(),
                static_cast<unsigned long long>(s.points), s.images, s.seconds);
  });
}

}  // namespace limner::cli
