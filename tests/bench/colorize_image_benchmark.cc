// Coloring one 1280x1024 image over a 1 M-point scene on one core:
// projection, z-buffer visibility, edge mask, bilinear sampling, candidates.
// Target (issue "Engine and offline pipeline"): <= 25 ms here.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <tuple>
#include <vector>

#include "engine/color/image_colorizer.h"

namespace limner {
namespace {

struct Fixture {
  Camera camera;
  Rigid3d world_from_camera;
  Scene scene;
  std::vector<uint8_t> pixels;
  ImageView view;

  Fixture() {
    camera.name = "bench";
    camera.width = 1280, camera.height = 1024;
    camera.fx = camera.fy = 900, camera.cx = 640, camera.cy = 512;
    camera.dist = {-0.28, 0.08, 1e-4, -2e-4, -0.01, 0, 0, 0};
    camera.Finalize();
    // Camera at the origin looking along +y (world): optical z = world y.
    Eigen::Matrix3d R;
    R << 1, 0, 0, 0, 0, 1, 0, -1, 0;
    world_from_camera = Rigid3d(Eigen::Quaterniond(R), Eigen::Vector3d(0, 0, 1.5));
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> U(0, 1);
    const size_t n = 1'000'000;
    // 70 % on a facade 12 m away, 20 % on the ground, 10 % on poles in between.
    for (size_t i = 0; i < n; ++i) {
      Eigen::Vector3f p, nrm;
      const float k = U(rng);
      if (k < 0.7f) {
        p = {-10 + 20 * U(rng), 12.0f, -1.5f + 10 * U(rng)};
        nrm = {0, -1, 0};
      } else if (k < 0.9f) {
        p = {-10 + 20 * U(rng), 1 + 11 * U(rng), -1.5f};
        nrm = {0, 0, 1};
      } else {
        const float a = 6.2832f * U(rng);
        const float cx = (i % 5) * 3.0f - 6.0f;
        p = {cx + 0.1f * std::cos(a), 6 + 0.1f * std::sin(a), -1.5f + 5 * U(rng)};
        nrm = {std::cos(a), std::sin(a), 0};
      }
      scene.point_ids.push_back(static_cast<uint32_t>(i));
      scene.positions.push_back(p);
      scene.normals.push_back(nrm);
      scene.spacing.push_back(0.03f);
    }
    // Real scenes arrive in scan or tile order, spatially coherent; sort the
    // random points into 0.5 m cells so memory access resembles that.
    std::vector<size_t> order(n);
    for (size_t i = 0; i < n; ++i) order[i] = i;
    auto key = [&](size_t i) {
      const Eigen::Vector3f& p = scene.positions[i];
      return std::make_tuple(int(std::floor(p.z() * 2)), int(std::floor(p.x() * 2)),
                             int(std::floor(p.y() * 2)));
    };
    std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return key(a) < key(b); });
    Scene sorted;
    for (size_t i : order) {
      sorted.point_ids.push_back(static_cast<uint32_t>(sorted.point_ids.size()));
      sorted.positions.push_back(scene.positions[i]);
      sorted.normals.push_back(scene.normals[i]);
      sorted.spacing.push_back(scene.spacing[i]);
    }
    scene = std::move(sorted);
    pixels.resize(size_t(camera.width) * camera.height * 3);
    for (auto& b : pixels) b = static_cast<uint8_t>(rng());
    view = ImageView{pixels.data(), camera.width, camera.height, size_t(camera.width) * 3};
  }
};

void BM_ColorizeImage1M(benchmark::State& state) {
  static Fixture f;
  ImageColorizerOptions options;
  CandidateList out;
  ImageColorizeStats stats;
  for (auto _ : state) {
    out.clear();
    ColorizeImage(f.scene, f.camera, f.world_from_camera, f.view, 0, 1.0f, options, &out, &stats);
    benchmark::DoNotOptimize(out.data());
  }
  state.counters["scene_points"] = static_cast<double>(stats.scene_points);
  state.counters["projected"] = static_cast<double>(stats.projected);
  state.counters["candidates"] = static_cast<double>(stats.candidates);
  state.counters["occluded"] = static_cast<double>(stats.occluded);
}
// The minimum over repetitions is the least noisy figure on a shared machine.
double Min(const std::vector<double>& v) { return *std::min_element(v.begin(), v.end()); }

BENCHMARK(BM_ColorizeImage1M)
    ->Unit(benchmark::kMillisecond)
    ->MinTime(2.0)
    ->ComputeStatistics("min", Min);

// The projection stage alone, to see where the time goes.
void BM_ProjectScene1M(benchmark::State& state) {
  static Fixture f;
  ProjectedPoints pts;
  for (auto _ : state) {
    ProjectScene(f.scene, f.camera, f.world_from_camera, VisibilityOptions{}, &pts);
    benchmark::DoNotOptimize(pts.u.data());
  }
}
BENCHMARK(BM_ProjectScene1M)
    ->Unit(benchmark::kMillisecond)
    ->MinTime(1.0)
    ->ComputeStatistics("min", Min);

}  // namespace
}  // namespace limner

BENCHMARK_MAIN();
