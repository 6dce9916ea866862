#include "core/align/aligner.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include "core/align/projection.h"
#include "core/align/ransac.h"
#include "core/common/kdtree.h"
#include "core/common/voxel_hash.h"

namespace mapkeep::align {
namespace {

using Clock = std::chrono::steady_clock;
double Seconds(Clock::time_point a) {
  return std::chrono::duration<double>(Clock::now() - a).count();
}

std::string Pct(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.0f%%", 100.0 * v);
  return b;
}
std::string Num(double v, const char* fmt = "%.2f") {
  char b[32];
  std::snprintf(b, sizeof b, fmt, v);
  return b;
}

int64_t CellKey(float x, float y, float inv) {
  const int64_t ix = static_cast<int64_t>(std::floor(x * inv));
  const int64_t iy = static_cast<int64_t>(std::floor(y * inv));
  return (ix << 32) ^ (iy & 0xffffffffLL);
}

// The points of `in` voxel-filtered: VoxelDownsample's points bit for bit, on all cores and
// without copying the cloud first.
PointCloud Prefilter(const PointCloud& in, float voxel_m, int num_threads) {
  PointCloud c;
  c.points = voxel_m > 0 ? VoxelDownsamplePoints(in.points, voxel_m, num_threads) : in.points;
  return c;
}

/// Map points inside the session's footprint (after T_map_session) grown by `margin_m`.
std::vector<Eigen::Vector3f> CropToSession(const std::vector<Eigen::Vector3f>& map,
                                           const Eigen::AlignedBox3f& session_box,
                                           const Isometry3d& T_map_session, float margin_m) {
  Eigen::AlignedBox3f box;
  for (int k = 0; k < 8; ++k) {
    const Eigen::Vector3f corner = session_box.corner(static_cast<Eigen::AlignedBox3f::CornerType>(k));
    box.extend((T_map_session.cast<float>() * corner));
  }
  box.min().array() -= margin_m;
  box.max().array() += margin_m;
  std::vector<Eigen::Vector3f> out;
  out.reserve(map.size());
  for (const auto& p : map)
    if (box.contains(p)) out.push_back(p);
  return out;
}

/// Points of `cloud` in the cells (`cell_m`) that `near` occupies after T, or next to one
/// (26-neighbourhood).
std::vector<Eigen::Vector3f> CropToNeighbourhood(const std::vector<Eigen::Vector3f>& cloud,
                                                 const std::vector<Eigen::Vector3f>& near,
                                                 const Isometry3d& T, float cell_m) {
  const float inv = 1.0f / cell_m;
  const Eigen::Isometry3f Tf = T.cast<float>();
  VoxelMap occupied(near.size() / 16 + 16);
  std::vector<VoxelKey> keys;
  Eigen::AlignedBox3f box;
  for (const auto& p : near) {
    const Eigen::Vector3f q = Tf * p;
    box.extend(q);
    const VoxelKey k = ToVoxelKey(q, inv);
    if (occupied.Insert(k, static_cast<uint32_t>(keys.size())) == keys.size()) keys.push_back(k);
  }
  VoxelMap cells(keys.size() * 9 + 16);
  for (const auto& k : keys)
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) cells.Insert({k.x + dx, k.y + dy, k.z + dz}, 0);
  box.min().array() -= cell_m;
  box.max().array() += cell_m;
  std::vector<Eigen::Vector3f> out;
  for (const auto& p : cloud)
    if (box.contains(p) && cells.Find(ToVoxelKey(p, inv)) != VoxelMap::kEmpty) out.push_back(p);
  return out;
}

std::string CheckCloud(const PointCloud& c, const char* what) {
  if (c.size() < 30)
    return std::string(what) + " has " + std::to_string(c.size()) +
           " points, at least 30 are needed";
  for (const auto& p : c.points)
    if (!p.allFinite()) return std::string(what) + " contains NaN/Inf coordinates";
  return "";
}

struct Coarse {
  std::vector<Isometry3d> hypotheses;
  std::vector<int> inliers;
  std::vector<bool> tilted;
  int matches = 0;
};

/// z offset and (optionally) roll/pitch from the lowest heights of the BEV cells both clouds
/// occupy: dz(x, y) = map_min_z - session_min_z ~= a x + b y + c (least squares on the cells
/// within 0.5 m of the median). pitch = -a, roll = b (small angles).
Isometry3d LiftToThreeD(const Eigen::Isometry2d& T2, const Projection& map_bev,
                        const Projection& ses_bev, const CoarseParams& p, bool* tilted) {
  std::vector<Eigen::Vector3d> samples;  // (x_map, y_map, dz)
  const ProjectionGrid& sg = ses_bev.grid;
  const ProjectionGrid& mg = map_bev.grid;
  for (int r = 0; r < sg.height_px; ++r)
    for (int c = 0; c < sg.width_px; ++c) {
      const float zs = ses_bev.min_w.at<float>(r, c);
      if (std::isnan(zs)) continue;
      const Eigen::Vector3d centre = sg.CellCenter(c, r);
      const Eigen::Vector2d xy = T2 * centre.head<2>();
      const Eigen::Vector2d im = mg.ToImage(xy);
      const int mc = static_cast<int>(std::lround(im.x())), mr = static_cast<int>(std::lround(im.y()));
      if (!mg.Contains(mc, mr)) continue;
      const float zm = map_bev.min_w.at<float>(mr, mc);
      if (std::isnan(zm)) continue;
      samples.emplace_back(xy.x(), xy.y(), static_cast<double>(zm) - zs);
    }
  Isometry3d T = Isometry3d::Identity();
  T.linear().topLeftCorner<2, 2>() = T2.linear();
  T.translation().head<2>() = T2.translation();
  *tilted = false;
  if (samples.empty()) return T;
  std::vector<double> dz(samples.size());
  for (size_t i = 0; i < samples.size(); ++i) dz[i] = samples[i].z();
  std::nth_element(dz.begin(), dz.begin() + static_cast<long>(dz.size() / 2), dz.end());
  const double median = dz[dz.size() / 2];
  T.translation().z() = median;
  if (!p.estimate_tilt || samples.size() < 50) return T;
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
  Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  int n = 0;
  for (const auto& s : samples)
    if (std::abs(s.z() - median) < 0.5) {
      mean += s.head<2>();
      ++n;
    }
  if (n < 50) return T;
  mean /= n;
  for (const auto& s : samples) {
    if (std::abs(s.z() - median) >= 0.5) continue;
    const Eigen::Vector3d row(s.x() - mean.x(), s.y() - mean.y(), 1.0);
    A += row * row.transpose();
    rhs += row * s.z();
  }
  const Eigen::Vector3d abc = A.ldlt().solve(rhs);
  if (!abc.allFinite()) return T;
  const double pitch = -std::atan(abc.x()), roll = std::atan(abc.y());
  const double min_tilt = p.min_tilt_deg * M_PI / 180.0;
  if (std::abs(pitch) < min_tilt && std::abs(roll) < min_tilt) return T;
  if (std::abs(pitch) > 0.35 || std::abs(roll) > 0.35) return T;  // > 20 deg: not a tilt
  // Rotate about the centroid of the samples so the plane's offset stays where it was measured.
  Isometry3d R = Isometry3d::Identity();
  R.linear() = (Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()) *
                Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY())).toRotationMatrix();
  const Eigen::Vector3d pivot(mean.x(), mean.y(), 0.0);
  Isometry3d T_tilt = Isometry3d::Identity();
  T_tilt.linear() = R.linear();
  T_tilt.translation() = pivot - R.linear() * pivot + Eigen::Vector3d(0, 0, abc.z() - median);
  *tilted = true;
  return T_tilt * T;
}

Result<Coarse> CoarseAlign(const PointCloud& map, const PointCloud& ses, const CoarseParams& p) {
  Coarse out;
  const Eigen::AlignedBox3f mb = map.Bounds(), sb = ses.Bounds();
  const double extent = std::max({mb.sizes().x(), mb.sizes().y(), sb.sizes().x(), sb.sizes().y()});
  const double res = std::max(p.bev_resolution_m, extent / std::max(16, p.max_image_px));
  ProjectionParams pp;
  pp.view = ProjectionView::kBev;
  pp.resolution_m = res;
  pp.keep_point_indices = false;
  MAPKEEP_ASSIGN_OR_RETURN(Projection map_bev, Project(map, pp));
  MAPKEEP_ASSIGN_OR_RETURN(Projection ses_bev, Project(ses, pp));
  const cv::Mat map_img =
      BevFeatureImage(map_bev, PercentileZ(map, p.ground_percentile), p.feature_height_range_m);
  const cv::Mat ses_img =
      BevFeatureImage(ses_bev, PercentileZ(ses, p.ground_percentile), p.feature_height_range_m);
  std::vector<cv::KeyPoint> kp_m, kp_s;
  cv::Mat d_m, d_s;
  try {
    cv::Ptr<cv::ORB> orb = cv::ORB::create(p.orb_features, 1.2f, 8, 15, 0, 2,
                                           cv::ORB::HARRIS_SCORE, 31, p.orb_fast_threshold);
    orb->detectAndCompute(map_img, cv::noArray(), kp_m, d_m);
    orb->detectAndCompute(ses_img, cv::noArray(), kp_s, d_s);
    if (kp_m.size() < 2 || kp_s.size() < 2) return out;
    cv::BFMatcher matcher(cv::NORM_HAMMING);
    std::vector<std::vector<cv::DMatch>> knn;
    matcher.knnMatch(d_s, d_m, knn, 2);
    std::vector<Correspondence2d> corr;
    for (const auto& m : knn) {
      if (m.size() < 2) continue;
      if (m[0].distance >= p.nndr_ratio * m[1].distance) continue;  // NNDR ratio test
      Correspondence2d c;
      const cv::Point2f& ps = kp_s[static_cast<size_t>(m[0].queryIdx)].pt;
      const cv::Point2f& pm = kp_m[static_cast<size_t>(m[0].trainIdx)].pt;
      c.source = ses_bev.grid.FromImage({ps.x, ps.y});
      c.target = map_bev.grid.FromImage({pm.x, pm.y});
      corr.push_back(c);
    }
    out.matches = static_cast<int>(corr.size());
    if (corr.size() < 2) return out;
    Rigid2dRansacParams rp;
    rp.max_iterations = p.ransac_iterations;
    rp.inlier_threshold_m = std::max(p.ransac_inlier_m, 2.0 * res);
    rp.min_inliers = p.min_inliers;
    rp.top_k = p.top_k;
    rp.seed = p.seed;
    MAPKEEP_ASSIGN_OR_RETURN(Rigid2dRansacResult rr, EstimateRigid2dRansac(corr, rp));
    const size_t best_inliers = rr.hypotheses.empty() ? 0 : rr.hypotheses.front().inliers.size();
    for (const auto& h : rr.hypotheses) {
      if (static_cast<double>(h.inliers.size()) < p.min_relative_inliers * best_inliers) continue;
      bool tilted = false;
      out.hypotheses.push_back(LiftToThreeD(h.T_target_source, map_bev, ses_bev, p, &tilted));
      out.inliers.push_back(static_cast<int>(h.inliers.size()));
      out.tilted.push_back(tilted);
    }
  } catch (const cv::Exception& e) {
    return Status::Internal(std::string("coarse alignment (OpenCV) failed: ") + e.what());
  }
  return out;
}

/// Structure points of a cloud (see QualityGate::min_structure_inlier_ratio).
std::vector<Eigen::Vector3f> StructurePoints(const std::vector<Eigen::Vector3f>& pts) {
  VoxelMap cells(pts.size() / 4 + 16);
  std::vector<float> lo, hi;
  std::vector<uint32_t> cell_of(pts.size());
  for (size_t i = 0; i < pts.size(); ++i) {
    const VoxelKey k{static_cast<int32_t>(std::floor(pts[i].x())),
                     static_cast<int32_t>(std::floor(pts[i].y())), 0};
    const uint32_t id = cells.Insert(k, static_cast<uint32_t>(lo.size()));
    if (id == lo.size()) {
      lo.push_back(pts[i].z());
      hi.push_back(pts[i].z());
    }
    lo[id] = std::min(lo[id], pts[i].z());
    hi[id] = std::max(hi[id], pts[i].z());
    cell_of[i] = id;
  }
  std::vector<Eigen::Vector3f> out;
  for (size_t i = 0; i < pts.size(); ++i) {
    const uint32_t id = cell_of[i];
    if (hi[id] - lo[id] > 1.0f && pts[i].z() > lo[id] + 0.5f) out.push_back(pts[i]);
  }
  return out;
}

/// 3-D occupancy of the map at `cell_m`: which session points have map points in their
/// neighbourhood (the "both saw" part of QualityGate's structure measure).
class Occupancy3d {
 public:
  Occupancy3d(const std::vector<Eigen::Vector3f>& map, float cell_m)
      : inv_(1.0f / cell_m), cells_(map.size() / 8 + 16) {
    for (const auto& p : map) cells_.Insert(ToVoxelKey(p, inv_), 0);
  }
  /// The point's cell or one of its 26 neighbours holds map points.
  bool Near(const Eigen::Vector3f& p) const {
    const VoxelKey k = ToVoxelKey(p, inv_);
    for (int dz = -1; dz <= 1; ++dz)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx)
          if (cells_.Find({k.x + dx, k.y + dy, k.z + dz}) != VoxelMap::kEmpty) return true;
    return false;
  }

 private:
  float inv_;
  VoxelMap cells_;
};

struct Evaluator {
  const std::vector<Eigen::Vector3f>& map;  // prefiltered
  const std::vector<Eigen::Vector3f>& ses;
  const std::vector<Eigen::Vector3f>& raw_map;  // as given (AlignParams::full_resolution_fine)
  const std::vector<Eigen::Vector3f>& raw_ses;
  Eigen::AlignedBox3f ses_box;
  const OverlapIndex& overlap;
  const Occupancy3d& occupancy;
  const AlignParams& params;
  std::vector<Eigen::Vector3f> ses_structure;

  /// The gate's measures of pose T against `target` (the prefiltered map around the session):
  /// inlier ratios over the overlap and over the whole session (QualityGate).
  void MeasureOverlap(const std::vector<Eigen::Vector3f>& target, const Isometry3d& T,
                      AlignResult& r) const {
    const OverlapIndex::Measures m = overlap.Measure(ses, T);
    r.overlap = m.share;
    r.overlap_area_m2 = m.area_m2;
    KdTree3f tree(target);
    const Eigen::Isometry3f Tf = T.cast<float>();
    const float d_max = static_cast<float>(params.fine.inlier_distance_m);
    auto inliers = [&](const std::vector<Eigen::Vector3f>& pts, auto&& in_overlap, size_t* n_all,
                       size_t* n_in, size_t* n_in_inliers) {
      std::vector<Eigen::Vector3f> moved(pts.size());
      for (size_t i = 0; i < moved.size(); ++i) moved[i] = Tf * pts[i];
      const auto d = NearestDistances(moved, tree, d_max, params.num_threads);
      *n_all = *n_in = *n_in_inliers = 0;
      for (size_t i = 0; i < moved.size(); ++i) {
        const bool hit = std::isfinite(d[i]) && d[i] <= d_max;
        *n_all += hit ? 1 : 0;
        if (!in_overlap(moved[i])) continue;
        ++*n_in;
        *n_in_inliers += hit ? 1 : 0;
      }
    };
    size_t all = 0, in = 0, in_hit = 0;
    inliers(ses, [&](const Eigen::Vector3f& q) { return overlap.Contains(q); }, &all, &in, &in_hit);
    r.session_inlier_ratio = ses.empty() ? 0.0 : static_cast<double>(all) / ses.size();
    r.inlier_ratio = in ? static_cast<double>(in_hit) / in : 0.0;
    if (ses_structure.empty()) {  // nothing but ground: the gate cannot use structure
      r.session_structure_inlier_ratio = r.structure_inlier_ratio = 1.0;
      r.structure_inliers = 0;
      r.structure_inlier_area_m2 = std::numeric_limits<double>::infinity();
      return;
    }
    inliers(ses_structure, [&](const Eigen::Vector3f& q) { return occupancy.Near(q); }, &all, &in,
            &in_hit);
    r.session_structure_inlier_ratio = static_cast<double>(all) / ses_structure.size();
    r.structure_inlier_ratio = in ? static_cast<double>(in_hit) / in : 0.0;
    r.structure_inliers = in_hit;
    const double voxel = params.prefilter_voxel_m > 0 ? params.prefilter_voxel_m : 0.1;
    r.structure_inlier_area_m2 = static_cast<double>(in_hit) * voxel * voxel;
  }

  /// GICP from T_start with the stages of `schedule`; quality and gate measured against the
  /// coarse estimate T_coarse.
  Result<AlignResult> Run(const Isometry3d& T_coarse, const Isometry3d& T_start,
                          const std::vector<float>& schedule, const std::string& path,
                          int max_iterations = 0) const {
    AlignResult r;
    r.path = path;
    r.T_map_session = T_start;
    r.T_map_session_coarse = T_coarse;
    const float margin = static_cast<float>(
        2.0 * std::max(params.fine.max_correspondence_m,
                       3.0 * (schedule.empty() ? 0.0 : schedule.front())));
    const std::vector<Eigen::Vector3f> target = CropToSession(map, ses_box, T_start, margin);
    if (target.size() < 30) {
      r.rejection_reason = "the map has " + std::to_string(target.size()) +
                           " points where the session would lie (no overlap)";
      return r;
    }
    // Stages finer than the prefilter run on the clouds as given (AlignParams::full_resolution_fine).
    std::vector<float> stages, full_res;
    for (float v : schedule)
      (params.full_resolution_fine && params.prefilter_voxel_m > 0 && v < params.prefilter_voxel_m
           ? full_res
           : stages)
          .push_back(v);
    GicpParams gp = params.fine;
    gp.num_threads = params.num_threads;
    if (max_iterations > 0) gp.max_iterations = max_iterations;
    auto run = [&](const std::vector<Eigen::Vector3f>& source,
                   const std::vector<Eigen::Vector3f>& tgt, const std::vector<float>& sched,
                   int max_source_points, bool measure) -> Result<GicpResult> {
      GicpParams p = gp;
      p.voxel_schedule_m = sched;
      p.max_source_points = max_source_points;
      p.measure_quality = measure;
      auto g = RunGicp(source, tgt, r.T_map_session, p);
      if (!g.ok()) return g.status();
      r.T_map_session = g->T_target_source;
      r.fitness = g->fitness;
      r.inlier_ratio = g->inlier_ratio;
      r.rmse_m = g->rmse_m;
      r.iterations += g->iterations;
      r.converged = g->converged;
      return g;
    };
    auto rejected = [&](const Status& st) -> Result<AlignResult> {
      if (st.code() != StatusCode::kInvalidArgument) return st;
      r.rejection_reason = st.message();
      return r;
    };
    if (!stages.empty())
      if (auto g = run(ses, target, stages, 0, full_res.empty()); !g.ok()) return rejected(g.status());
    if (!full_res.empty()) {
      const double corr = std::max(gp.max_correspondence_m, 3.0 * full_res.front());
      const float cell =
          std::max({params.full_resolution_crop_cell_m, static_cast<float>(corr), 0.1f});
      const std::vector<Eigen::Vector3f> raw_target =
          CropToNeighbourhood(raw_map, ses, r.T_map_session, cell);
      auto g = run(raw_ses, raw_target, full_res, params.full_resolution_max_source_points, false);
      if (!g.ok()) {
        // Not enough points at full resolution: those stages on the prefiltered clouds.
        if (g.status().code() != StatusCode::kInvalidArgument) return g.status();
        if (auto h = run(ses, target, full_res, 0, true); !h.ok()) return rejected(h.status());
      } else {
        // Gate measures on the prefiltered clouds, as when every stage ran on them (so RunGicp
        // skipped its own on the raw ones).
        const RegistrationQuality q = MeasureRegistration(
            ses, target, r.T_map_session, full_res.back(), gp.inlier_distance_m, gp.num_threads);
        r.inlier_ratio = q.inlier_ratio;
        r.rmse_m = q.rmse_m;
      }
    }
    MeasureOverlap(target, r.T_map_session, r);
    r.coarse_fine_translation_m = TranslationError(T_coarse, r.T_map_session);
    r.coarse_fine_rotation_deg = RotationErrorDeg(T_coarse, r.T_map_session);
    const QualityGate& q = params.gate;
    std::vector<std::string> why;
    if (r.overlap < q.min_overlap) why.push_back("overlap " + Pct(r.overlap) + " below " + Pct(q.min_overlap));
    if (r.overlap_area_m2 < q.min_overlap_area_m2)
      why.push_back("overlap " + Num(r.overlap_area_m2, "%.0f") + " m^2 below " +
                    Num(q.min_overlap_area_m2, "%.0f") + " m^2");
    if (r.inlier_ratio < q.min_inlier_ratio)
      why.push_back("inlier ratio on the overlap " + Pct(r.inlier_ratio) + " below " +
                    Pct(q.min_inlier_ratio));
    if (r.structure_inlier_ratio < q.min_structure_inlier_ratio)
      why.push_back("structure inlier ratio on the overlap " + Pct(r.structure_inlier_ratio) +
                    " below " + Pct(q.min_structure_inlier_ratio));
    if (r.structure_inlier_area_m2 < q.min_structure_inlier_area_m2)
      why.push_back("matched structure " + Num(r.structure_inlier_area_m2, "%.1f") + " m^2 below " +
                    Num(q.min_structure_inlier_area_m2, "%.1f") + " m^2");
    if (r.rmse_m > q.max_rmse_m)
      why.push_back("RMSE " + Num(r.rmse_m, "%.3f") + " m above " + Num(q.max_rmse_m, "%.3f") + " m");
    const bool from_guess = path == "guess";
    const double max_m = from_guess ? q.max_guess_disagreement_m : q.max_disagreement_m;
    const double max_deg = from_guess ? q.max_guess_disagreement_deg : q.max_disagreement_deg;
    if (r.coarse_fine_translation_m > max_m || r.coarse_fine_rotation_deg > max_deg)
      why.push_back(std::string(from_guess ? "guess" : "coarse") + " and fine disagree by " +
                    Num(r.coarse_fine_translation_m) + " m / " +
                    Num(r.coarse_fine_rotation_deg, "%.1f") + " deg (limit " + Num(max_m) + " m / " +
                    Num(max_deg, "%.1f") + " deg)");
    r.accepted = why.empty();
    for (size_t i = 0; i < why.size(); ++i) r.rejection_reason += (i ? "; " : "") + why[i];
    return r;
  }
};

// Evidence for a pose: matched structure (an absolute amount, so a candidate that touches the
// map with a corner does not win on ratios), weighted by how consistently the overlap agrees.
double Evidence(const AlignResult& r) {
  const double matched =
      std::isfinite(r.structure_inlier_area_m2) ? r.structure_inlier_area_m2 : r.overlap_area_m2;
  return matched * r.structure_inlier_ratio * r.inlier_ratio;
}

// Candidate order: accepted first, then more evidence.
bool Better(const AlignResult& a, const AlignResult& b) {
  if (a.accepted != b.accepted) return a.accepted;
  return Evidence(a) > Evidence(b);
}

}  // namespace

OverlapIndex::OverlapIndex(const std::vector<Eigen::Vector3f>& map_points, float cell_m)
    : cell_m_(cell_m > 0 ? cell_m : 1.0f) {
  const float inv = 1.0f / cell_m_;
  cells_.reserve(map_points.size());
  for (const auto& p : map_points) cells_.push_back(CellKey(p.x(), p.y(), inv));
  std::sort(cells_.begin(), cells_.end());
  cells_.erase(std::unique(cells_.begin(), cells_.end()), cells_.end());
}

OverlapIndex::Measures OverlapIndex::Measure(const std::vector<Eigen::Vector3f>& session_points,
                                             const Isometry3d& T_map_session) const {
  const float inv = 1.0f / cell_m_;
  const Eigen::Isometry3f T = T_map_session.cast<float>();
  std::vector<int64_t> s;
  s.reserve(session_points.size());
  for (const auto& p : session_points) {
    const Eigen::Vector3f q = T * p;
    s.push_back(CellKey(q.x(), q.y(), inv));
  }
  std::sort(s.begin(), s.end());
  s.erase(std::unique(s.begin(), s.end()), s.end());
  Measures m;
  if (s.empty()) return m;
  size_t hit = 0;
  for (int64_t k : s)
    if (std::binary_search(cells_.begin(), cells_.end(), k)) ++hit;
  m.share = static_cast<double>(hit) / s.size();
  m.area_m2 = static_cast<double>(hit) * cell_m_ * cell_m_;
  return m;
}

bool OverlapIndex::Contains(const Eigen::Vector3f& p) const {
  const float inv = 1.0f / cell_m_;
  return std::binary_search(cells_.begin(), cells_.end(), CellKey(p.x(), p.y(), inv));
}

Status GateStatus(const AlignResult& r) {
  if (r.accepted) return Status::Ok();
  return Status::FailedPrecondition("alignment rejected: " + r.rejection_reason);
}

Result<AlignResult> AlignSession(const PointCloud& map_region, const PointCloud& session_map,
                                 const AlignParams& params, std::optional<Isometry3d> guess) {
  if (auto e = CheckCloud(map_region, "map region"); !e.empty()) return Status::InvalidArgument(e);
  if (auto e = CheckCloud(session_map, "session map"); !e.empty()) return Status::InvalidArgument(e);
  if (guess && !guess->matrix().allFinite())
    return Status::InvalidArgument("initial guess is not finite");
  const PointCloud map = Prefilter(map_region, params.prefilter_voxel_m, params.num_threads);
  const PointCloud ses = Prefilter(session_map, params.prefilter_voxel_m, params.num_threads);
  const OverlapIndex overlap(map.points, params.overlap_cell_m);
  const Occupancy3d occupancy(map.points, overlap.cell_m());
  const Evaluator eval{map.points, ses.points, map_region.points, session_map.points,
                       ses.Bounds(), overlap, occupancy, params, StructurePoints(ses.points)};

  const std::vector<float>& full = params.fine.voxel_schedule_m;
  std::vector<float> screen, rest;
  for (float v : full) (v >= params.screen_voxel_m ? screen : rest).push_back(v);
  if (screen.empty()) std::swap(screen, rest);

  AlignResult best;
  bool have_best = false;
  int tried = 0;
  double fine_s = 0.0;
  auto consider = [&](AlignResult r) {
    if (!have_best || Better(r, best)) {
      best = std::move(r);
      have_best = true;
    }
  };
  auto finish = [&](double coarse_s) {
    best.hypotheses_tried = tried;
    best.fine_time_s = fine_s;
    best.coarse_time_s = coarse_s;
    return best;
  };

  if (guess && params.use_guess) {
    // Screen from the guess with the cheap stages; refine only when it stayed near the guess on
    // structure that matches, else go to the coarse search.
    const auto t0 = Clock::now();
    MAPKEEP_ASSIGN_OR_RETURN(AlignResult r, eval.Run(*guess, *guess, screen, "guess",
                                                      params.screen_max_iterations));
    ++tried;
    const bool promising =
        r.coarse_fine_translation_m <= params.gate.max_guess_disagreement_m &&
        r.coarse_fine_rotation_deg <= params.gate.max_guess_disagreement_deg &&
        r.structure_inlier_ratio >= 0.5 * params.gate.min_structure_inlier_ratio;
    if ((promising || !params.coarse_if_guess_fails) && !rest.empty()) {
      const int screen_iterations = r.iterations;
      MAPKEEP_ASSIGN_OR_RETURN(r, eval.Run(*guess, r.T_map_session, rest, "guess"));
      r.iterations += screen_iterations;
    }
    fine_s += Seconds(t0);
    const bool ok = r.accepted;
    consider(std::move(r));
    if (ok || !params.coarse_if_guess_fails) return finish(0.0);
  }

  const auto tc = Clock::now();
  MAPKEEP_ASSIGN_OR_RETURN(Coarse coarse, CoarseAlign(map, ses, params.coarse));
  const double coarse_s = Seconds(tc);
  if (coarse.hypotheses.empty()) {
    if (!have_best) best = AlignResult{};
    best.coarse_matches = coarse.matches;
    best.rejection_reason =
        (have_best ? best.rejection_reason + "; " : std::string()) +
        "coarse alignment found no consistent BEV feature matches (" +
        std::to_string(coarse.matches) + " matches after the ratio test)";
    best.accepted = false;
    return finish(coarse_s);
  }
  // Screen every hypothesis with the cheap stages, then refine the best ones.
  struct Screened {
    AlignResult r;
    size_t h;
  };
  std::vector<Screened> screened;
  const auto ts = Clock::now();
  for (size_t h = 0; h < coarse.hypotheses.size(); ++h) {
    const std::string path = coarse.tilted[h] ? "coarse+tilt" : "coarse";
    MAPKEEP_ASSIGN_OR_RETURN(AlignResult r,
                             eval.Run(coarse.hypotheses[h], coarse.hypotheses[h], screen, path,
                                      params.screen_max_iterations));
    screened.push_back({std::move(r), h});
    ++tried;
  }
  fine_s += Seconds(ts);
  std::stable_sort(screened.begin(), screened.end(),
                   [](const Screened& a, const Screened& b) { return Better(a.r, b.r); });
  for (size_t k = 0; k < screened.size() && static_cast<int>(k) < std::max(1, params.max_refined); ++k) {
    const size_t h = screened[k].h;
    const auto t0 = Clock::now();
    AlignResult r;
    if (rest.empty()) {
      r = screened[k].r;
    } else {
      MAPKEEP_ASSIGN_OR_RETURN(r, eval.Run(coarse.hypotheses[h], screened[k].r.T_map_session, rest,
                                           screened[k].r.path));
      r.iterations += screened[k].r.iterations;
    }
    fine_s += Seconds(t0);
    r.coarse_matches = coarse.matches;
    r.coarse_inliers = coarse.inliers[h];
    const bool ok = r.accepted;
    consider(std::move(r));
    if (ok) break;
  }
  return finish(coarse_s);
}

std::vector<Isometry3d> ComposeScanPoses(const Isometry3d& T_map_session,
                                         const std::vector<Isometry3d>& T_session_scan) {
  std::vector<Isometry3d> out;
  out.reserve(T_session_scan.size());
  for (const auto& T : T_session_scan) out.push_back(T_map_session * T);
  return out;
}

Result<ScanSessionAlignment> AlignScanSession(const PointCloud& map_region,
                                              const std::vector<PointCloud>& scans_sensor,
                                              const std::vector<Isometry3d>& T_session_scan,
                                              const AlignParams& params,
                                              std::optional<Isometry3d> guess,
                                              float accumulate_voxel_m) {
  if (scans_sensor.size() != T_session_scan.size())
    return Status::InvalidArgument("session has " + std::to_string(scans_sensor.size()) +
                                   " scans but " + std::to_string(T_session_scan.size()) + " poses");
  if (scans_sensor.empty()) return Status::InvalidArgument("session has no scans");
  PointCloud accumulated;
  size_t total = 0;
  for (const auto& s : scans_sensor) total += s.size();
  accumulated.points.reserve(total);
  for (size_t i = 0; i < scans_sensor.size(); ++i) {
    const Eigen::Isometry3f T = T_session_scan[i].cast<float>();
    for (const auto& p : scans_sensor[i].points)
      if (p.allFinite()) accumulated.points.push_back(T * p);
  }
  if (accumulate_voxel_m > 0) accumulated = VoxelDownsample(accumulated, accumulate_voxel_m);
  ScanSessionAlignment out;
  out.session_map_points = accumulated.size();
  MAPKEEP_ASSIGN_OR_RETURN(out.alignment, AlignSession(map_region, accumulated, params, guess));
  out.T_map_scan = ComposeScanPoses(out.alignment.T_map_session, T_session_scan);
  return out;
}

}  // namespace mapkeep::align
