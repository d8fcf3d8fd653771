// WriteSynthBundle: lays out the street, plans the LiDAR schedule so the map
// reaches the requested point count along the whole path, writes the camera,
// poses, rendered images and then streams map.ply and colors.ply chunk by
// chunk (memory stays bounded for any point count).
#include "engine/synth/synth.h"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <memory>
#include <mutex>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <vector>

#include "engine/core/check.h"
#include "engine/core/parallel.h"
#include "engine/io/atomic_file.h"
#include "engine/io/camera_yaml.h"
#include "engine/io/ply_io.h"
#include "engine/io/pose_io.h"
#include "engine/synth/camera_render.h"
#include "engine/synth/ground_truth.h"
#include "engine/synth/lidar_sim.h"
#include "engine/synth/rig_path.h"
#include "engine/synth/street_layout.h"
#include "engine/synth/synth_random.h"

namespace limner::synth {
namespace {

namespace fs = std::filesystem;

constexpr double kNominalSpeed = 1.2;      // m/s along the path
constexpr uint64_t kChunkBeams = 1 << 16;  // kept beams per LiDAR work item

template <typename T>
void CheckRange(const char* name, T value, T lo, T hi) {
  if (!(value >= lo && value <= hi)) {
    std::ostringstream msg;
    msg << "synth option '" << name << "' must be in [" << lo << ", " << hi << "], got " << value;
    throw Error(msg.str());
  }
}

std::string ImageName(int i) {
  char name[32];
  std::snprintf(name, sizeof(name), "img_%04d.png", i);
  return name;
}

class Progress {
 public:
  explicit Progress(bool enabled) : enabled_(enabled) {}
  void Line(const std::string& text) {
    if (!enabled_) return;
    std::lock_guard<std::mutex> lock(mutex_);
    std::cerr << "synth: " << text << "\n" << std::flush;
  }
  // Prints "<label> N%" whenever N crosses a multiple of 5.
  void Percent(const std::string& label, uint64_t done, uint64_t total, const std::string& suffix) {
    if (!enabled_ || total == 0) return;
    const int pct = static_cast<int>(100 * done / total);
    if (pct / 5 == last_ / 5 && last_label_ == label) return;
    last_ = pct;
    last_label_ = label;
    Line(label + " " + std::to_string(pct) + "%" + suffix);
  }

 private:
  bool enabled_;
  std::mutex mutex_;
  int last_ = -1;
  std::string last_label_;
};

uint64_t CountReturnsParallel(const LidarSimulator& lidar, int threads) {
  const uint64_t kept = lidar.kept_beams();
  const int tasks = static_cast<int>((kept + kChunkBeams - 1) / kChunkBeams);
  std::atomic<uint64_t> total{0};
  ParallelForEach(tasks, threads, [&](int task) {
    const uint64_t j0 = static_cast<uint64_t>(task) * kChunkBeams;
    total += lidar.CountReturns(j0, std::min(kept, j0 + kChunkBeams));
  });
  return total.load();
}

struct LidarPlan {
  double duration = 0;
  double stride = 1;
  uint64_t returns = 0;
};

// Chooses the path duration (slower than the nominal speed only when the
// LiDAR's firing rate cannot otherwise deliver the points) and the beam
// stride, and counts the exact number of returns.
LidarPlan PlanLidar(const Scene& scene, const SynthOptions& o, const LidarSpec& spec, int threads) {
  LidarPlan plan;
  plan.duration = o.path_length_m / kNominalSpeed;
  double target_beams = -1;  // kept beams wanted; < 0 until a pilot has run
  for (int attempt = 0; attempt < 12; ++attempt) {
    RigPath rig(o.path_length_m, plan.duration, o.seed);
    LidarSimulator lidar(scene, rig, spec, o.range_noise_m, o.seed);
    lidar.set_densify(o.densify);
    const double total = static_cast<double>(lidar.total_beams());
    if (target_beams < 0) {
      // Pilot: ~200k beams spread over the whole path give the return rate.
      lidar.set_stride(std::max(1.0, total / 2e5));
      const double rate = static_cast<double>(CountReturnsParallel(lidar, threads)) /
                          std::max<uint64_t>(1, lidar.kept_beams());
      LIMNER_CHECK(rate > 0.01, "synth: LiDAR pilot found almost no returns");
      target_beams = static_cast<double>(o.points) * 1.01 / rate;
    }
    if (target_beams > total) {
      plan.duration *= target_beams / total * 1.01;
      continue;
    }
    plan.stride = total / target_beams;
    lidar.set_stride(plan.stride);
    plan.returns = CountReturnsParallel(lidar, threads);
    if (plan.returns >= o.points) return plan;
    target_beams *= static_cast<double>(o.points) / std::max<uint64_t>(1, plan.returns) * 1.005;
  }
  LIMNER_THROW("synth: could not plan a LiDAR schedule reaching " << o.points << " points");
}

void WriteText(const fs::path& path, const std::string& text) {
  WriteFileAtomically(path.string(), text);
}

}  // namespace

void SynthOptions::Validate() const {
  CheckRange<uint64_t>("points", points, 1000, 2'000'000'000);
  CheckRange("images", images, 1, 10000);
  CheckRange("path_length_m", path_length_m, 10.0, 1000.0);
  CheckRange("max_rotation_error_deg", max_rotation_error_deg, 0.0, 90.0);
  CheckRange("max_translation_error_m", max_translation_error_m, 0.0, 10.0);
  CheckRange("width", width, 64, 8192);
  CheckRange("height", height, 64, 8192);
  CheckRange("exposure_spread", exposure_spread, 0.0, 0.9);
  CheckRange("noise_sigma", noise_sigma, 0.0, 100.0);
  CheckRange("motion_blur_images", motion_blur_images, 0, images);
  CheckRange("motion_blur_px", motion_blur_px, 1, 200);
  CheckRange("underexposed_images", underexposed_images, 0, images);
  CheckRange("underexposed_gain", underexposed_gain, 0.01, 1.0);
  CheckRange("range_noise_m", range_noise_m, 0.0, 1.0);
  CheckRange("threads", threads, 0, 1024);
  CheckRange("densify", densify, 1, 1000);
}

SynthSummary WriteSynthBundle(const std::string& out_dir, const SynthOptions& o) {
  o.Validate();
  const auto start = std::chrono::steady_clock::now();
  auto elapsed = [&] {
    char text[32];
    std::snprintf(text, sizeof(text), " (%.1f s)",
                  std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
    return std::string(text);
  };
  const int threads = ResolveThreads(o.threads);
  Progress progress(o.progress);

  const fs::path root(out_dir);
  try {
    fs::create_directories(root / "images");
    fs::create_directories(root / "ground_truth");
    // Images of an earlier, larger bundle in the same directory would not be
    // listed in image_poses.txt but still be found by a directory scan.
    for (const auto& entry : fs::directory_iterator(root / "images")) {
      const std::string name = entry.path().filename().string();
      if (name.size() == 12 && name.rfind("img_", 0) == 0 && entry.path().extension() == ".png" &&
          std::all_of(name.begin() + 4, name.begin() + 8, ::isdigit) &&
          std::stoi(name.substr(4, 4)) >= o.images) {
        fs::remove(entry.path());
      }
    }
  } catch (const fs::filesystem_error& e) {
    LIMNER_THROW("synth: cannot prepare '" << out_dir << "': " << e.code().message());
  }

  {
    std::ostringstream msg;
    msg << "building a " << o.path_length_m << " m street, " << o.images << " images of " << o.width
        << "x" << o.height << ", >= " << o.points << " points, " << threads << " threads";
    if (o.densify > 1) msg << ", " << o.densify << " samples per return";
    progress.Line(msg.str());
  }
  const Scene scene = BuildStreetScene(o.path_length_m, o.seed);
  const LidarSpec spec;
  progress.Line("planning the LiDAR schedule");
  const LidarPlan plan = PlanLidar(scene, o, spec, threads);
  {
    std::ostringstream msg;
    msg << "LiDAR: " << plan.returns << " points over " << plan.duration
        << " s of driving, one beam in " << std::fixed << std::setprecision(1) << plan.stride
        << elapsed();
    progress.Line(msg.str());
  }
  const RigPath rig(o.path_length_m, plan.duration, o.seed);
  LidarSimulator lidar(scene, rig, spec, o.range_noise_m, o.seed);
  lidar.set_densify(o.densify);
  lidar.set_stride(plan.stride);

  // Camera, poses and exposures.
  const Camera camera = MakeSynthCamera(o.width, o.height);
  WriteText(root / "camera.yaml", CameraToYaml(camera));
  const std::vector<CameraShot> shots = MakeCameraShots(rig, o.images, o.seed);
  std::vector<NamedPose> reference, coarse;
  std::vector<Rigid3d> reference_poses;
  std::vector<double> gains;
  std::string exposure_txt;
  for (int i = 0; i < o.images; ++i) {
    const std::string name = ImageName(i);
    const Rigid3d& ref = shots[i].world_from_camera;
    Rng rng(HashKey(StreamKey(o.seed, Stream::kCoarsePose), static_cast<uint64_t>(i)));
    Eigen::Vector3d axis(rng.Normal(), rng.Normal(), rng.Normal());
    axis.normalize();
    const double angle = rng.Uniform(0, o.max_rotation_error_deg) * M_PI / 180.0;
    Eigen::Vector3d dir(rng.Normal(), rng.Normal(), rng.Normal());
    dir.normalize();
    const double offset = rng.Uniform(0, o.max_translation_error_m);
    reference.push_back({name, ref});
    coarse.push_back({name, PerturbCameraPose(ref, angle * axis, offset * dir)});
    reference_poses.push_back(ref);
    Rng gain_rng(HashKey(StreamKey(o.seed, Stream::kExposure), static_cast<uint64_t>(i)));
    gains.push_back(1.0 + o.exposure_spread * gain_rng.Uniform(-1, 1));
  }
  // The true colors are albedo at the session's mean exposure: no method can
  // recover an absolute exposure, so the gains' geometric mean is exactly 1.
  double log_mean = 0;
  for (double g : gains) log_mean += std::log(g) / gains.size();
  for (int i = 0; i < o.images; ++i) {
    // Rounded to what exposure.txt holds, so the file is exact.
    gains[i] = std::round(gains[i] / std::exp(log_mean) * 1e6) / 1e6;
    char line[96];
    std::snprintf(line, sizeof(line), "%s %.6f\n", ImageName(i).c_str(), gains[i]);
    exposure_txt += line;
  }
  WriteText(root / "image_poses.txt", FormatImagePoses(coarse));
  WriteText(root / "ground_truth" / "reference_poses.txt", FormatImagePoses(reference));
  WriteText(root / "ground_truth" / "exposure.txt", exposure_txt);

  // Images. The degraded ones are spread evenly over the path (the dark
  // ones offset from the blurred ones' spacing, so the two sets rarely
  // meet) and named in ground_truth/FILE.
  auto spread = [&](int count, double offset, const char* file) {
    std::vector<char> picked(o.images, 0);
    std::string names;
    for (int k = 0; k < count; ++k) {
      const int i = static_cast<int>((k + offset) * o.images / count);
      picked[i] = 1;
      names += ImageName(i) + "\n";
    }
    if (count > 0) WriteText(root / "ground_truth" / file, names);
    return picked;
  };
  const std::vector<char> blurred = spread(o.motion_blur_images, 0.5, "motion_blurred.txt");
  const std::vector<char> dark = spread(o.underexposed_images, 0.25, "underexposed.txt");
  {
    const PixelRays rays(camera, 4, threads);
    std::atomic<int> done{0};
    auto render = [&](int i, int render_threads) {
      ExposureSettings exposure;
      exposure.gain = gains[i];
      exposure.noise_sigma = o.noise_sigma;
      exposure.noise_key =
          HashKey(StreamKey(o.seed, Stream::kImageNoise), static_cast<uint64_t>(i));
      cv::Mat image =
          RenderImage(scene, camera, rays, reference_poses[i], exposure, render_threads);
      if (dark[i]) image.convertTo(image, -1, o.underexposed_gain, 0);
      if (blurred[i]) {
        // A shaken frame: the exposure smeared along the image rows (after
        // the noise, which it smooths too: the edges are what it is about).
        const cv::Mat kernel = cv::Mat::ones(1, o.motion_blur_px, CV_32F) / o.motion_blur_px;
        cv::filter2D(image, image, -1, kernel);
      }
      std::vector<uchar> png;
      LIMNER_CHECK(cv::imencode(".png", image, png), "synth: PNG encoding failed");
      WriteText(root / "images" / ImageName(i),
                std::string(reinterpret_cast<const char*>(png.data()), png.size()));
      progress.Line("rendering image " + std::to_string(++done) + "/" + std::to_string(o.images) +
                    elapsed());
    };
    if (o.images >= 2 * threads) {
      ParallelForEach(o.images, threads, [&](int i) { render(i, 1); });
    } else {
      for (int i = 0; i < o.images; ++i) render(i, threads);
    }
  }

  // Map and ground-truth colors, streamed in time order.
  {
    PlyMapWriter map((root / "map.ply").string(), plan.returns, /*has_intensity=*/o.intensity,
                     /*has_timestamp=*/true);
    ColorsPlyWriter colors((root / "ground_truth" / "colors.ply").string(), plan.returns);
    const VisibilityCounter visibility(scene, camera, reference_poses);
    struct Chunk {
      LidarPoints points;
      std::vector<uint8_t> visible;
    };
    const uint64_t kept = lidar.kept_beams();
    const uint64_t chunks = (kept + kChunkBeams - 1) / kChunkBeams;
    const int batch = 2 * threads;
    std::vector<Chunk> work(batch);
    PointCloud cloud;
    uint64_t written = 0;
    for (uint64_t first = 0; first < chunks; first += batch) {
      const int n = static_cast<int>(std::min<uint64_t>(batch, chunks - first));
      ParallelForEach(n, threads, [&](int k) {
        Chunk& c = work[k];
        c.points.clear();
        const uint64_t j0 = (first + k) * kChunkBeams;
        lidar.Simulate(j0, std::min(kept, j0 + kChunkBeams), &c.points);
        c.visible.resize(c.points.size());
        const size_t group = static_cast<size_t>(o.densify);
        for (size_t p = 0; p < c.points.size(); ++p) {
          // A jittered sample lies within a beam footprint of its return
          // (the group's first point): it sees what the return sees.
          if (p % group != 0) {
            c.visible[p] = c.visible[p - p % group];
            continue;
          }
          c.visible[p] = o.ground_truth_visibility ? visibility.Count(c.points.positions[p]) : 255;
        }
      });
      for (int k = 0; k < n; ++k) {
        Chunk& c = work[k];
        LIMNER_CHECK(written + c.points.size() <= plan.returns,
                     "synth: LiDAR returned more points than counted");
        cloud.positions = c.points.positions;
        cloud.intensity = c.points.intensity;
        cloud.timestamp = c.points.timestamp;
        map.Append(cloud);
        colors.Append(c.points.positions, c.points.true_rgb, c.visible);
        written += c.points.size();
      }
      progress.Percent("lidar", written, plan.returns, elapsed());
    }
    LIMNER_CHECK(written == plan.returns,
                 "synth: LiDAR returned " << written << " points, counted " << plan.returns);
    map.Commit();
    colors.Commit();
  }

  SynthSummary summary;
  summary.points = plan.returns;
  summary.images = o.images;
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;  // the caller prints it
}

}  // namespace limner::synth
