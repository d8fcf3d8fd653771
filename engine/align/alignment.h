// Target-free 3D-2D estimation of one image's pose against its local scene,
// starting from the coarse pose: LiDAR depth-discontinuity and intensity
// edges against the image's edges, coarse search then Ceres on SE(3).
#pragma once

#include <string>
#include <utility>
#include <vector>

#include "engine/align/road_structure.h"
#include "engine/color/scene.h"
#include "engine/core/camera.h"
#include "engine/core/image_view.h"
#include "engine/core/rigid3.h"

namespace limner {

struct AlignOptions {
  // Bounds of the coarse search around the start (the coarse pose is a guess).
  double search_rotation_deg = 6.0;
  double search_translation_m = 0.35;
  int threads = 1;  // the per-image job is single-threaded by default

  // Guard: a refinement is accepted only with this many LiDAR edge points,
  // this many image edge pixels, a better score than the start and a
  // Hessian whose smallest/largest eigenvalue ratio (translation scaled by
  // the median edge depth, so both blocks are in radians) exceeds this.
  int min_edge_points = 200;
  int min_image_edge_pixels = 500;
  double min_condition = 1e-4;
  // Match gates (full-resolution px) of the coarse-to-fine stages; the
  // pyramid level of each stage is chosen so the gate spans >= ~8 level px.
  double gate_coarse_px = 30.0, gate_mid_px = 10.0, gate_fine_px = 3.0;
  int seeds = 3;                // coarse-search seeds refined at the coarsest level
  int outer_iterations = 2;     // re-cull + re-solve rounds per stage (at most)
  double inlier_gate_px = 5.0;  // reprojection_error_px counts distances within this
  // Prior on the camera centre: a start-centre offset of search_translation_m
  // costs as much as every edge point being this many px off (0 = none).
  double translation_prior_px = 0.25;
  // Photometric (NID) stages and guard, used when the scene has intensity
  // for at least min_nid_samples visible points: a moved pose is accepted
  // only if its NID is lower than the start's by min_nid_gain.
  int min_nid_samples = 300;
  int nid_samples = 40000, nid_coarse_samples = 12000;
  int nid_fine_samples = 20000;  // the full-resolution polish (most evaluations)
  double min_nid_gain = 0.002;
  // The photometric score compares local contrast, not raw values: the image
  // minus its blur of this sigma (px) against each point's intensity minus
  // the mean of its image neighbourhood of this radius (px). Raw values
  // correlate through scene-wide trends (sky above road, intensity falling
  // with range) that real scans share with many wrong poses.
  double nid_highpass_px = 10.0;
  int nid_local_contrast_px = 20;
  // Wide rotation-only photometric grid search on the coarsest level
  // (+-wide_search_deg in steps of wide_step_deg); its best distinct minima
  // join the edge search's seeds. 0 disables it.
  double wide_search_deg = 6.0, wide_step_deg = 1.0;
  int wide_candidates = 4, wide_keep = 2, wide_samples = 6000;
  // A move of 3 degrees or more (translation counted at the median depth)
  // must also improve the edge score by this fraction, ramping up from
  // 1.5 degrees: an image of something else still offers a slightly better
  // NID and edge score somewhere, but not a clearly better one.
  double min_edge_gain = 0.05;
  // Multi-start agreement: rejected when another basin, this far away in
  // the image (median sample displacement), scores a photometric NID within
  // ambiguity_nid of the best.
  // The distance is at least ambiguity_deg of rotation at the focal length:
  // on sparse real scans the polish from different starts scatters a few
  // tenths of a degree within one basin.
  double ambiguity_px = 8.0, ambiguity_nid = 0.002, ambiguity_deg = 0.75;
  // The multi-start (half-resolution) photometric polish minimizes
  // NID + w * (mean edge distance clipped at 10 px) / 10 with
  // w = nid_edge_weight * trust, the full-resolution polish the same with
  // nid_fine_edge_weight; trust is the edge inlier fraction at the edge
  // result ramped from 0 at edge_trust_inliers[0] to 1 at [1]. Measured on
  // the four OpenCalib scenes from four 5.2 deg starts each (16 runs): mean
  // refined rotation error 0.25 -> 0.16 deg (0.06/0.24: 0.16, 0.06/0.12:
  // 0.17, multi-start term alone 0.19, fine term alone 0.24). The fine term
  // also cuts the photometric bias on the synthetic street from a perfect
  // start (last stage 0.042 deg / 3.3 cm -> 0.009 deg / 0.7 cm).
  double nid_edge_weight = 0.04, nid_fine_edge_weight = 0.24;
  double edge_trust_inliers[2] = {0.5, 0.7};
  // At least this fraction of the LiDAR edge points within inlier_gate_px
  // of an image edge at the end.
  double min_inlier_fraction = 0.3;
  // The same two guards when the scene has no intensity (no photometric
  // check): measured on the synthetic street with intensity stripped, the
  // edge-only fits accepted 4.3-5.6 deg off had 225-283 edge points and
  // 0.72-0.84 of them on image edges, the ones within 1.1 deg 308-460 and
  // 0.87-0.90.
  int edge_only_min_edge_points = 300;
  double edge_only_min_inlier_fraction = 0.85;
  // When the edges and the photometric score are rejected, a street image
  // whose scene has intensity is tried once more on road paint, poles and
  // the image's vertical (road_structure.h); an accepted result is
  // `refined` with method "road" and a reprojection error of at least
  // road_min_error_px (the edges' RMS at that pose), so its colors lose to
  // any edge-refined image in the reliability merge.
  // The edges and the NID, too weak to align such an image, must still not
  // contradict the road's pose: its edge score no more than road_max_edge_loss
  // (a fraction) above the start's, its NID no more than road_max_nid_loss.
  // Measured at accepted road poses: edge score -11..+1.5 %, NID -0.019..+0.001.
  bool road_fallback = true;
  double road_min_error_px = 10.0;
  double road_max_edge_loss = 0.03, road_max_nid_loss = 0.005;
  RoadStructureOptions road;
  // Sparse scans (a 16-beam spinning LiDAR sees ~2 k points and ~150 edge
  // points in a narrow view): a scene with fewer than min_edge_points edge
  // points but at least sparse_min_edge_points, and at least min_nid_samples
  // photometric samples, is still estimated; its count guards use the floor.
  int sparse_min_edge_points = 20;
  // A scene whose intensity scores a NID above this everywhere on a coarse
  // grid of rotations about the start is treated as one without intensity
  // (issue 17: 0.997 at the start and at the reference on a 64-beam street
  // scan). Measured on this grid: random intensity on the synthetic street
  // 0.9979-0.9980; the synthetic street from 5 deg starts at most 0.9948; the
  // real VLP-16, OS-64 and OpenCalib frames 0.964-0.986. A narrow margin.
  double max_informative_nid = 0.9965;
  // The inlier-fraction guard also passes a photometric result whose fraction
  // grew by this factor from the start (clutter-rich images keep the
  // absolute fraction low at the right pose too: 0.10-0.27 on the OS-64 garage).
  double inlier_growth = 1.25;
  // Multi-start agreement, the guard of weak evidence (a sparse scene, or an
  // inlier fraction below min_inlier_fraction): the estimator runs again from
  // agreement_starts starts turned agreement_turn_deg about tetrahedral axes
  // of the camera; at least agreement_min_agree of them must end within
  // agreement_tol_deg of the result, or the image stays coarse. The accepted
  // pose is the mean of the result and the runs that agree with it (on the
  // real tuning frames: median refined error 0.50 -> 0.35 deg). 0 starts
  // turns the test off (and weak results are then refused).
  int agreement_starts = 4, agreement_min_agree = 3;
  double agreement_turn_deg = 1.0, agreement_tol_deg = 1.0;
  void Validate() const;
};

// How an accepted pose was found: the edge and photometric stages, or the
// road fallback. kNone while the pose is the start.
enum class AlignMethod { kNone, kEdges, kRoad };
// "", "edges", "road": the spellings of report.json.
const char* AlignMethodName(AlignMethod method);
// Throws limner::Error naming any other spelling.
AlignMethod ParseAlignMethod(const std::string& name);

struct AlignResult {
  Rigid3d world_from_camera;  // refined, or the start when rejected
  bool refined = false;       // accepted; else the start is kept
  std::string reason;         // why it was rejected (empty when refined)
  AlignMethod method = AlignMethod::kNone;
  bool road_tried = false;
  RoadStructureResult road;                  // the fallback's figures when road_tried
  double reprojection_error_px = 0;          // robust RMS point-to-edge distance, full resolution
  double score_before = 0, score_after = 0;  // alignment cost at start and end (lower is better)
  int edge_points = 0;
  int depth_edge_points = 0, intensity_edge_points = 0;
  int image_edge_pixels = 0;
  double inlier_fraction = 0;  // edge points within inlier_gate_px at the end
  double condition = 0;        // smallest / largest eigenvalue of the scaled Hessian
  int seeds_tried = 0;
  bool sparse = false;  // estimated in the sparse tier (fewer than min_edge_points edges)
  bool intensity_uninformative = false;  // NID near 1 everywhere: aligned on depth edges only
  double nid_probe = 1;             // lowest NID of the coarse rotation grid (BestNidOverRotations)
  int agreement_runs = 0;           // extra starts run by the agreement guard
  double agreement_spread_deg = 0;  // farthest of their results from this one
  double nid_before = 1, nid_after = 1;  // photometric score at start and end (lower is better)
  int nid_samples = 0, nid_evaluations = 0;
  int nid_reused = 0;  // of the evaluations, revisits answered from the search's memo
  // The pose after each stage ("search", "edges", "nid", ...), for diagnosis.
  std::vector<std::pair<std::string, Rigid3d>> stage_poses;
  double time_ms = 0;
  double time_edges_ms = 0, time_search_ms = 0, time_refine_ms = 0, time_nid_ms = 0;
};

// `scene` should be extracted at the coarse pose with a frustum margin and
// carry intensity when the map has it.
AlignResult AlignImage(const Scene& scene, const Camera& camera,
                       const Rigid3d& coarse_world_from_camera, const ImageView& image,
                       const AlignOptions& options);

}  // namespace limner
