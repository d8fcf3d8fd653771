// Target-free alignment of one 1280x1024 image against a 500 k-point scene
// on one core (issue "Target-free 3D-2D estimation": <= 1 s per image).
// Stage times are reported as counters.
//
// Development driver: `align_benchmark --bundle DIR [--perturb DEG M]
// [--rpy ROLL PITCH YAW] [--max-images N] [--json FILE] [--hp SIGMA RADIUS]
// [--wide DEG STEP] [--markings] [--opt NAME VALUE]... [--poses-out FILE]
// [--compare POSES]` runs AlignImage on every image of a session bundle and
// prints per-image errors against DIR/ground_truth/reference_poses.txt;
// --poses-out writes the refined poses as an image_poses.txt, --compare
// measures each refined pose against another estimate of it (e.g. made from
// another scan of the same rig).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <string>
#include <vector>

#include "engine/align/alignment.h"
#include "engine/align/road_markings.h"
#include "engine/core/check.h"
#include "engine/io/atomic_file.h"
#include "engine/io/pose_io.h"
#include "engine/synth/align_driver.h"
#include "engine/synth/synthetic_scene.h"

namespace limner {
namespace {

const SyntheticAlignScene& Fixture() {
  static const SyntheticAlignScene* s = [] {
    SyntheticAlignOptions o;
    o.width = 1280, o.height = 1024, o.focal = 1000;
    o.points = 260000;  // the generator over-fills: this gives a ~500 k-point scene
    return new SyntheticAlignScene(MakeSyntheticAlignScene(o));
  }();
  return *s;
}

void BM_AlignImage(benchmark::State& state) {
  const SyntheticAlignScene& s = Fixture();
  const Rigid3d start = PerturbCameraPose(
      s.world_from_camera, Eigen::Vector3d(1.0, -0.8, 0.9).normalized() * (3.0 * M_PI / 180),
      Eigen::Vector3d(0.08, -0.06, 0.1));
  AlignResult r;
  double edges = 0, search = 0, refine = 0, nid = 0, total = 0;
  for (auto _ : state) {
    r = AlignImage(s.scene, s.camera, start, s.view(), AlignOptions());
    edges += r.time_edges_ms, search += r.time_search_ms, refine += r.time_refine_ms;
    nid += r.time_nid_ms, total += r.time_ms;
  }
  const double n = static_cast<double>(state.iterations());
  state.counters["scene_points"] = static_cast<double>(s.scene.size());
  state.counters["edges_ms"] = edges / n;
  state.counters["search_ms"] = search / n;
  state.counters["refine_ms"] = refine / n;
  state.counters["nid_ms"] = nid / n;
  state.counters["total_ms"] = total / n;
  state.counters["edge_points"] = r.edge_points;
  state.counters["refined"] = r.refined;
  state.counters["rot_err_deg"] =
      RotationDistanceDeg(r.world_from_camera.rotation, s.world_from_camera.rotation);
  state.counters["trans_err_m"] =
      (r.world_from_camera.translation - s.world_from_camera.translation).norm();
  state.counters["reproj_px"] = r.reprojection_error_px;
  state.counters["nid_evals"] = r.nid_evaluations;
  state.counters["nid_reused"] = r.nid_reused;
}
BENCHMARK(BM_AlignImage)->Unit(benchmark::kMillisecond)->Iterations(3);

int RunBundle(int argc, char** argv) {
  AlignEvalOptions o;
  std::string dir;
  std::string json_path, poses_path;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--bundle" && i + 1 < argc) {
      dir = argv[++i];
    } else if (a == "--perturb" && i + 2 < argc) {
      o.perturb_rotation_deg = std::atof(argv[++i]);
      o.perturb_translation_m = std::atof(argv[++i]);
    } else if (a == "--rpy" && i + 3 < argc) {
      o.rpy_start = true;
      o.roll_deg = std::atof(argv[++i]);
      o.pitch_deg = std::atof(argv[++i]);
      o.yaw_deg = std::atof(argv[++i]);
    } else if (a == "--max-images" && i + 1 < argc) {
      o.max_images = std::atoi(argv[++i]);
    } else if (a == "--markings") {
      o.markings = true;
    } else if (a == "--debug" && i + 1 < argc) {
      o.debug_dir = argv[++i];
    } else if (a == "--hp" && i + 2 < argc) {
      o.align.nid_highpass_px = std::atof(argv[++i]);
      o.align.nid_local_contrast_px = std::atoi(argv[++i]);
    } else if (a == "--wide" && i + 2 < argc) {
      o.align.wide_search_deg = std::atof(argv[++i]);
      o.align.wide_step_deg = std::atof(argv[++i]);
    } else if (a == "--opt" && i + 2 < argc) {
      // Development sweeps: --opt NAME VALUE for a few numeric options.
      const std::string name = argv[++i];
      const double v = std::atof(argv[++i]);
      AlignOptions& al = o.align;
      if (name == "translation_prior_px") {
        al.translation_prior_px = v;
      } else if (name == "nid_fine_samples") {
        al.nid_fine_samples = static_cast<int>(v);
      } else if (name == "nid_samples") {
        al.nid_samples = static_cast<int>(v);
      } else if (name == "ambiguity_nid") {
        al.ambiguity_nid = v;
      } else if (name == "nid_edge_weight") {
        al.nid_edge_weight = v;
      } else if (name == "nid_fine_edge_weight") {
        al.nid_fine_edge_weight = v;
      } else if (name == "edge_trust_lo") {
        al.edge_trust_inliers[0] = v;
      } else if (name == "edge_trust_hi") {
        al.edge_trust_inliers[1] = v;
      } else if (name == "frustum_margin_px") {
        o.frustum_margin_px = v;
      } else if (name == "min_edge_points") {
        // A huge value refuses every edge result at once: the road fallback alone.
        al.min_edge_points = static_cast<int>(v);
        al.edge_only_min_edge_points = std::max(al.edge_only_min_edge_points, al.min_edge_points);
        al.sparse_min_edge_points =
            std::min(std::max(al.sparse_min_edge_points, 6), al.min_edge_points);
        if (v >= 1e5) al.sparse_min_edge_points = al.min_edge_points;
      } else if (name == "agreement_starts") {
        al.agreement_starts = static_cast<int>(v);
        al.agreement_min_agree = std::min(al.agreement_min_agree, al.agreement_starts);
      } else if (name == "agreement_min_agree") {
        al.agreement_min_agree = static_cast<int>(v);
      } else if (name == "agreement_tol_deg") {
        al.agreement_tol_deg = v;
      } else if (name == "agreement_turn_deg") {
        al.agreement_turn_deg = v;
      } else if (name == "max_informative_nid") {
        al.max_informative_nid = v;
      } else if (name == "road_fallback") {
        al.road_fallback = v != 0;
      } else if (name == "road_pole_weight") {
        al.road.pole_weight = v;
      } else if (name == "road_roll_weight") {
        al.road.roll_weight = v;
      } else if (name == "road_local_median_m") {
        al.road.local_median_m = v;
      } else if (name == "marking_tophat_px") {
        o.marking.tophat_px = static_cast<int>(v);
      } else if (name == "marking_blur_px") {
        o.marking.blur_px = v;
      } else if (name == "marking_search_roll") {
        o.marking.search_roll = v != 0;
      } else {
        std::cerr << "unknown option " << name << "\n";
        return 2;
      }
    } else if (a == "--json" && i + 1 < argc) {
      json_path = argv[++i];
    } else if (a == "--poses-out" && i + 1 < argc) {
      poses_path = argv[++i];
    } else if (a == "--compare" && i + 1 < argc) {
      o.compare_poses_path = argv[++i];
    } else if (a == "--seed" && i + 1 < argc) {
      o.seed = static_cast<unsigned>(std::atoi(argv[++i]));
    } else {
      std::cerr << "unknown argument " << a << "\n";
      return 2;
    }
  }
  const std::vector<AlignEvalRow> rows = EvaluateAlignmentOnBundle(dir, o, &std::cout);
  std::vector<double> rot, trans, disp, ms;
  int refined = 0, good = 0;
  for (const AlignEvalRow& r : rows) {
    refined += r.result.refined;
    good += r.result.refined && r.rot_after_deg <= 0.3;
    rot.push_back(r.rot_after_deg), trans.push_back(r.trans_after_m);
    disp.push_back(r.disp_after_px), ms.push_back(r.result.time_ms);
  }
  auto median = [](std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  std::cout << "images " << rows.size() << " refined " << refined << " refined<=0.3deg " << good
            << " median rot " << median(rot) << " deg, trans " << median(trans) << " m, disp "
            << median(disp) << " px, time " << median(ms) << " ms\n";
  if (!poses_path.empty()) {
    std::vector<NamedPose> poses;
    for (const AlignEvalRow& r : rows) poses.push_back({r.name, r.result.world_from_camera});
    WriteFileAtomically(poses_path, FormatImagePoses(poses));
  }
  if (!json_path.empty()) {
    std::ofstream j(json_path);
    LIMNER_CHECK(j, "cannot write " << json_path);
    j << std::setprecision(6) << "{\"bundle\": \"" << dir << "\", \"images\": " << rows.size()
      << ", \"refined\": " << refined << ", \"refined_within_0_3_deg\": " << good
      << ", \"median_rotation_error_deg\": " << median(rot)
      << ", \"median_translation_error_m\": " << median(trans)
      << ", \"median_displacement_px\": " << median(disp) << ", \"median_time_ms\": " << median(ms)
      << ", \"rows\": [";
    for (size_t k = 0; k < rows.size(); ++k) {
      const AlignEvalRow& r = rows[k];
      std::string reason;
      for (char c : r.result.reason) reason += (c == '"' || c == '\\') ? '\'' : c;
      j << (k ? ", " : "") << "{\"name\": \"" << r.name << "\", \"status\": \""
        << (r.result.refined ? "refined" : "coarse") << "\", \"reason\": \"" << reason
        << "\", \"rotation_error_deg\": " << r.rot_after_deg
        << ", \"rotation_error_before_deg\": " << r.rot_before_deg
        << ", \"translation_error_m\": " << r.trans_after_m
        << ", \"displacement_px\": " << r.disp_after_px
        << ", \"displacement_before_px\": " << r.disp_before_px << ", \"error_rot_cam_deg\": ["
        << r.error_rot_cam_deg.x() << ", " << r.error_rot_cam_deg.y() << ", "
        << r.error_rot_cam_deg.z() << "]"
        << ", \"nid_before\": " << r.result.nid_before << ", \"nid_probe\": " << r.result.nid_probe
        << ", \"sparse\": " << (r.result.sparse ? "true" : "false")
        << ", \"agreement_spread_deg\": " << r.result.agreement_spread_deg
        << ", \"time_ms\": " << r.result.time_ms << ", \"method\": \""
        << AlignMethodName(r.result.method) << "\"";
      if (r.has_compare)
        j << ", \"compare\": {\"rotation_deg\": " << r.rot_to_compare_deg
          << ", \"displacement_px\": " << r.disp_to_compare_px
          << ", \"its_rotation_error_deg\": " << r.compare_rot_to_reference_deg
          << ", \"its_displacement_px\": " << r.compare_disp_to_reference_px << "}";
      if (r.result.road_tried) {
        const RoadStructureResult& q = r.result.road;
        j << ", \"road\": {\"accepted\": " << (q.accepted ? "true" : "false")
          << ", \"score_start\": " << q.score_start << ", \"score\": " << q.score
          << ", \"distinct_basin\": " << q.runner_up << ", \"paint_ncc\": " << q.paint_ncc
          << ", \"pole_z\": " << q.pole_z << ", \"roll_image_deg\": " << q.roll_image_deg
          << ", \"roll_pose_deg\": " << q.roll_pose_deg
          << ", \"ground_points\": " << q.ground_points << ", \"pole_points\": " << q.pole_points
          << ", \"vertical_segments\": " << q.vertical_segments << ", \"time_ms\": " << q.time_ms
          << "}";
      }
      const MarkingAudit& m = r.markings;
      if (o.markings && r.has_reference) {
        j << ", \"markings\": {\"valid\": " << (m.valid ? "true" : "false")
          << ", \"ground_points\": " << m.ground_points << ", \"points\": " << m.points;
        if (m.valid)
          j << ", \"ncc_start\": " << (m.start_valid ? m.ncc_start : 0)
            << ", \"ncc_reference\": " << m.ncc_reference
            << ", \"refined_valid\": " << (m.refined_valid ? "true" : "false")
            << ", \"ncc_refined\": " << m.ncc_refined << ", \"ncc_optimum\": " << m.ncc_optimum
            << ", \"optimum_rot_cam_deg\": [" << m.optimum_rot_cam_deg.x() << ", "
            << m.optimum_rot_cam_deg.y() << ", " << m.optimum_rot_cam_deg.z()
            << "], \"optimum_to_reference_deg\": " << m.optimum_to_reference_deg
            << ", \"optimum_to_refined_deg\": " << m.optimum_to_refined_deg;
        j << "}";
      }
      j << "}";
    }
    j << "]}\n";
  }
  return 0;
}

}  // namespace
}  // namespace limner

int main(int argc, char** argv) {
  for (int i = 1; i < argc; ++i)
    if (std::strcmp(argv[i], "--bundle") == 0) return limner::RunBundle(argc, argv);
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
