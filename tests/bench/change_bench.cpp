// change_bench: see tests/bench/change.cmake. Usage:
//   change_bench [--quick] [--preset block|campus|district] [--speed-points N] [--no-speed]
//                [--no-quality] [--seed S]... [--diagnose] [--no-image] [--no-ray-truth]
//                [--no-return-range M] [--align-prefilter M] [--align-no-full-res] [--align-full-res-cap N]
//                [--true-pose] [--through-radius M] [--guard-bins N] [--emerging-behind M]
// --seed (repeatable; default 7) picks the world; the sessions' seeds follow it.
// Prints a markdown section on stdout (figures quoted in the issue-7 report).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <map>
#include <optional>
#include <random>
#include <set>
#include <string>

#include "core/common/allocator.h"
#include "core/change/image_change.h"
#include "core/change/voxel_change.h"
#include "core/common/kdtree.h"
#include "core/common/parallel.h"
#include "core/common/semantic.h"
#include "core/eval/metrics.h"
#include "core/pipeline/process.h"
#include "core/sim/simulator.h"
#include "tests/bench/baselines.h"

namespace mapkeep {
namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

struct Row {
  std::string name;
  size_t points = 0;
  double coverage = 0, ghost = 0, residue = 0, added = 0, unobserved = 0;
  double residue_e1 = 0, unobserved_e1 = 0;  // truths with epoch 1's line of sight
  double coverage_r = 0, residue_r = 0, added_r = 0, unobserved_r = 0;  // ray-sampled truth
  double unobserved_r_any = 0;  // ray truth, standing condition left out (RayTruth::unobserved_any)
  double ghost_w = 0;  // ghost_ratio against the whole epoch-1 static surface (observable or not)
  double ac = 0, com = 0, cd = 0, mme = 0, awd = 0;
};

struct RayTruth {
  PointCloud gt;             // epoch-1 static samples a beam of either session ended at
  eval::ChangeTruth change;  // removed: a session beam went through; added: one ended at;
                             // prior_unobserved: no session beam came near, and the surface
                             // unchanged in epoch 1 (sampling is deterministic: epoch 1's whole
                             // static surface holds the same sample, within 0.05 m)
  /// prior_unobserved with the unchanged condition left out: also the prior samples within
  /// 0.4 m of epoch 1's surface that are not on it, which the "removed" truth (> 0.4 m) does not
  /// take either (the bottom 0.4 m of a demolished wall, within 0.4 m of the ground).
  eval::ChangeTruth unobserved_any;
  /// Epoch 1's whole static surface: a map point on a real surface that no session can see
  /// (a wall an extension now hides) is no remnant, so ghost_ratio is also given against it.
  const PointCloud* whole = nullptr;
};

Row Evaluate(const std::string& name, const PointCloud& map, const PointCloud& gt, const eval::ChangeTruth& truth,
             const eval::ChangeTruth& truth_e1, const RayTruth& ray, bool mapeval) {
  Row r;
  r.name = name;
  r.points = map.size();
  eval::MapQualityParams mq;
  mq.register_to_gt = false;
  mq.downsample_voxel_m = 0.05f;
  mq.compute_mme = mapeval;
  mq.mme_max_points = 200000;
  mq.compute_awd = mapeval;
  auto q = eval::EvaluateMapQuality(map, gt, mq);
  if (q.ok()) {
    r.coverage = q->per_tau[0].coverage;
    r.ghost = q->per_tau[0].ghost_ratio;
    r.ac = q->per_tau[0].ac_m;
    r.com = q->per_tau[0].com;
    r.cd = q->chamfer_m;
    r.mme = q->mme;
    r.awd = q->awd.awd_m;
  } else {
    std::fprintf(stderr, "%s: %s\n", name.c_str(), q.status().ToString().c_str());
  }
  PointCloud plain = map;
  plain.change.clear();  // the metric counts what is in the map
  auto c = eval::EvaluateChanges(plain, truth);
  if (c.ok()) {
    r.residue = c->removed_residue;
    r.added = c->added_coverage;
    r.unobserved = c->unobserved_kept;
  }
  auto c1 = eval::EvaluateChanges(plain, truth_e1);
  if (c1.ok()) {
    r.residue_e1 = c1->removed_residue;
    r.unobserved_e1 = c1->unobserved_kept;
  }
  if (!ray.gt.empty()) {
    eval::MapQualityParams mr = mq;
    mr.compute_mme = mr.compute_awd = false;
    if (ray.whole) {
      auto qw = eval::EvaluateMapQuality(map, *ray.whole, mr);
      if (qw.ok()) r.ghost_w = qw->per_tau[0].ghost_ratio;
    }
    auto qr = eval::EvaluateMapQuality(map, ray.gt, mr);
    if (qr.ok()) r.coverage_r = qr->per_tau[0].coverage;
    auto cr = eval::EvaluateChanges(plain, ray.change);
    if (cr.ok()) {
      r.residue_r = cr->removed_residue;
      r.added_r = cr->added_coverage;
      r.unobserved_r = cr->unobserved_kept;
    }
    if (auto ca = eval::EvaluateChanges(plain, ray.unobserved_any); ca.ok()) r.unobserved_r_any = ca->unobserved_kept;
  }
  return r;
}

// ---- ray-sampled truth ----
// METRICS.md 2 read literally: a sample is observable when "at least one ray of the input
// sessions could have hit" it. The default truth treats the beams as continuous (any direction
// from the session's positions within range and FOV), so a surface between two beams of a 32-beam
// LiDAR counts as observable although no ray came near it, and coverage then measures the
// sensor's sampling. Here the sessions' actual beams (their true poses, the simulator's beam
// pattern) are cast noise-free in their epoch's scene, and each sample is classified per beam
// passing within kRaySampleRadius of it: hit (the beam's return lies within the radius of it,
// so a map holding that return covers it at tau = 0.2 m) or through (the beam went on beyond it).
constexpr float kRaySampleRadius = 0.2f;
float g_no_return_range_m = 0;  // --no-return-range M (study of the no-return sight range)
float g_through_radius_m = -1;      // --through-radius M (ScanViewParams::through_radius_m; < 0: default)
float g_emerging_behind_m = -1;     // --emerging-behind M (VoxelChangeParams::emerging_behind_m; < 0: default)
int g_guard_bins = -1;              // --guard-bins N (ScanViewParams::no_return_guard_bins; < 0: default)
float g_align_prefilter_m = 0.3f;  // --align-prefilter M (the pipeline's default is 0.2)
bool g_true_pose = false;           // --true-pose: T_map_session from the truth (alignment skipped)
bool g_align_full_res = true;       // --align-no-full-res: AlignParams::full_resolution_fine = false
int g_align_full_res_cap = -1;      // --align-full-res-cap N (AlignParams::full_resolution_max_source_points; < 0: default)

struct BeamImages {
  int beams = 0, cols = 0;
  double down = 0, up = 0, min_range = 0, max_range = 0;
  std::vector<Eigen::Vector3d> dirs;          // sensor frame, beams x cols
  std::vector<Isometry3d> T_scan_map;
  std::vector<std::vector<float>> range;      // per scan, per beam; +inf: no hit
};

BeamImages CastBeams(const sim::World& world, const sim::SimSession& s) {
  BeamImages bi;
  const sim::LidarParams& l = s.lidar;
  bi.beams = l.beams;
  bi.cols = l.Columns();
  bi.up = l.FovUpDeg() * M_PI / 180.0;
  bi.down = l.FovDownDeg() * M_PI / 180.0;
  bi.min_range = l.min_range_m;
  bi.max_range = l.max_range_m;
  for (int b = 0; b < bi.beams; ++b) {
    const double el = bi.beams == 1 ? 0.0 : bi.down + (bi.up - bi.down) * b / (bi.beams - 1);
    for (int c = 0; c < bi.cols; ++c) {
      const double az = 2.0 * M_PI * c / bi.cols;
      bi.dirs.emplace_back(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
    }
  }
  const sim::EpochScene scene(world, s.epoch);
  for (size_t i = 0; i < s.T_session_scan_true.size(); ++i) {
    const Isometry3d T = s.T_map_session * s.T_session_scan_true[i];
    bi.T_scan_map.push_back(T.inverse());
    std::vector<float> r(bi.dirs.size(), std::numeric_limits<float>::infinity());
    ParallelFor(bi.dirs.size(), [&](size_t b, size_t e) {
      for (size_t k = b; k < e; ++k) {
        const auto hit = scene.Cast(T.translation(), T.linear() * bi.dirs[k], bi.max_range);
        if (hit) r[k] = static_cast<float>(hit->range_m);
      }
    });
    bi.range.push_back(std::move(r));
  }
  return bi;
}

enum : uint8_t { kSightHit = 1, kSightThrough = 2 };

// Per sample: kSightHit | kSightThrough over every scan's beams passing within the radius.
std::vector<uint8_t> RaySight(const BeamImages& bi, const std::vector<Eigen::Vector3f>& samples) {
  std::vector<uint8_t> out(samples.size(), 0);
  const double d_el = bi.beams > 1 ? (bi.up - bi.down) / (bi.beams - 1) : 1.0;
  const double d_az = 2.0 * M_PI / bi.cols;
  ParallelFor(samples.size(), [&](size_t b, size_t e) {
    for (size_t i = b; i < e; ++i) {
      uint8_t sight = 0;
      for (size_t sc = 0; sc < bi.T_scan_map.size() && sight != (kSightHit | kSightThrough); ++sc) {
        const Eigen::Vector3d d = bi.T_scan_map[sc] * samples[i].cast<double>();
        const double rho = d.norm();
        if (rho < bi.min_range || rho > bi.max_range) continue;
        // Beams whose angular distance can be within the radius: a window around the nearest.
        const double ang_tol = std::asin(std::min(1.0, kRaySampleRadius / rho));
        const double el = std::asin(d.z() / rho), az = std::atan2(d.y(), d.x());
        const int b_lo = static_cast<int>(std::floor((el - ang_tol - bi.down) / d_el));
        const int b_hi = static_cast<int>(std::ceil((el + ang_tol - bi.down) / d_el));
        const double az_tol = ang_tol / std::max(0.05, std::cos(el));
        const int c_lo = static_cast<int>(std::floor((az - az_tol) / d_az));
        const int c_hi = static_cast<int>(std::ceil((az + az_tol) / d_az));
        for (int bb = std::max(0, b_lo); bb <= std::min(bi.beams - 1, b_hi); ++bb)
          for (int cc = c_lo; cc <= c_hi; ++cc) {
            const int c = ((cc % bi.cols) + bi.cols) % bi.cols;
            const size_t k = static_cast<size_t>(bb) * bi.cols + c;
            const double along = bi.dirs[k].dot(d);
            if (along <= 0) continue;
            if ((d - along * bi.dirs[k]).squaredNorm() > double(kRaySampleRadius) * kRaySampleRadius) continue;
            const double r = bi.range[sc][k];
            if (r > along + kRaySampleRadius) sight |= kSightThrough;
            else if (std::isfinite(r) && (d - r * bi.dirs[k]).squaredNorm() <= double(kRaySampleRadius) * kRaySampleRadius)
              sight |= kSightHit;  // the return itself within the radius (and so within tau)
          }
      }
      out[i] = sight;
    }
  });
  return out;
}

// --diagnose: where the voxel lifelong map loses against the union, by stage (persistence on
// the prior / session, change: obsolete / co-existing ceded) and by true class.
struct Loss {
  std::map<std::string, size_t> by_cause;
  std::map<std::string, size_t> by_label;
  size_t total = 0;
};
void PrintLoss(const char* what, const Loss& l) {
  std::printf("%s: %zu samples\n", what, l.total);
  for (const auto& [k, v] : l.by_cause) std::printf("    cause %-28s %zu\n", k.c_str(), v);
  for (const auto& [k, v] : l.by_label) std::printf("    label %-28s %zu\n", k.c_str(), v);
}
std::string LabelGroup(uint16_t l) {
  if (l >= 40 && l < 50) return "ground(" + std::to_string(l) + ")";
  return std::to_string(l);
}
void Diagnose(const pipeline::ProcessOutput& out, const PointCloud& prior_raw, const PointCloud& session_map,
              const PointCloud& gt1, const PointCloud& whole1, const eval::ChangeTruth& truth,
              const pipeline::SessionMap& sm, const pipeline::ProcessParams& pp,
              const std::vector<Eigen::Vector3f>* ray_unobserved) {
  const float tau = 0.2f;
  KdTree3f t_life(out.lifelong_map.points), t_prior(prior_raw.points), t_sess(session_map.points),
      t_sprior(out.static_prior.points), t_ssess(out.static_session.points), t_delta(out.delta_map.points);
  // Which lifelong points come from the prior: exact copies of static_prior points.
  auto cause_of = [&](const Eigen::Vector3f& g) -> std::string {
    if (t_life.AnyWithin(g, tau)) return "";
    const bool in_p = t_prior.AnyWithin(g, tau), in_s = t_sess.AnyWithin(g, tau);
    if (!in_p && !in_s) return "in neither input";
    std::string c;
    if (in_p) c += t_sprior.AnyWithin(g, tau) ? (t_delta.AnyWithin(g, tau) ? "prior:obsolete" : "prior:ceded")
                                              : "prior:persistence";
    if (in_s) c += std::string(c.empty() ? "" : "+") + (t_ssess.AnyWithin(g, tau) ? "session:change" : "session:persistence");
    return c;
  };
  // Change class of the nearest static prior point (for "prior:change").
  Loss cov, unobs, added;
  for (size_t i = 0; i < gt1.size(); ++i) {
    const std::string c = cause_of(gt1.points[i]);
    if (c.empty()) continue;
    ++cov.total;
    ++cov.by_cause[c];
    ++cov.by_label[LabelGroup(gt1.label.empty() ? 0 : gt1.label[i])];
  }
  for (const auto& p : truth.prior_unobserved) {
    const std::string c = cause_of(p);
    if (c.empty()) continue;
    ++unobs.total;
    ++unobs.by_cause[c];
  }
  for (const auto& p : truth.added_surface) {
    const std::string c = cause_of(p);
    if (c.empty()) continue;
    ++added.total;
    ++added.by_cause[c];
  }
  std::printf("\n### diagnosis (voxel detector)\n\n```\n");
  PrintLoss("coverage: GT samples not covered", cov);
  PrintLoss("unobserved prior samples lost", unobs);
  PrintLoss("added samples not covered", added);
  // Residue: which lifelong points keep the removed surface.
  Loss res;
  for (const auto& p : truth.removed_surface) {
    uint32_t j;
    float d2;
    if (!t_life.Nearest(p, &j, &d2) || d2 > tau * tau) continue;
    ++res.total;
    uint32_t k;
    float e2;
    const bool from_prior = t_sprior.Nearest(out.lifelong_map.points[j], &k, &e2) && e2 == 0.0f;
    ++res.by_cause[std::string(from_prior ? "prior " : "session ") +
                   ChangeClassName(static_cast<ChangeClass>(out.lifelong_map.change[j]))];
  }
  PrintLoss("removed samples still in the map", res);
  // The detector's view of the residue: re-run change on the static maps (the run's session map).
  {
    const auto prior_obs = change::ObservedRegion::FromFootprint(change::Footprint2D(out.static_prior.points, 2.0f, 1));
    auto ch = change::DetectVoxelChanges(out.static_prior, out.static_session, sm.observed, prior_obs, pp.voxel, &sm.views);
    if (ch.ok() && !ch->prior_sight.empty()) {
      const char* const sight[] = {"unchanged", "no sight", "obsolete", "completed"};  // prior_sight values
      Loss r2;
      for (const auto& p : truth.removed_surface) {
        uint32_t j;
        float d2;
        if (!t_life.Nearest(p, &j, &d2) || d2 > tau * tau) continue;
        uint32_t k;
        float e2;
        if (!t_sprior.Nearest(out.lifelong_map.points[j], &k, &e2) || e2 != 0.0f) continue;
        const uint32_t v = ch->prior_grid.groups.index.Find(ToVoxelKey(out.static_prior.points[k], 1.0f / ch->prior_grid.voxel_size_m));
        if (v == VoxelMap::kEmpty) continue;
        ++r2.total;
        const change::SightTally t = sm.views.Look(out.static_prior.points[k], ch->prior_grid.normals[v]);
        ++r2.by_cause[std::string(sight[ch->prior_sight[v]]) + (ch->prior_in_overlap[v] ? " in-overlap" : " outside") +
                      " t" + std::to_string(std::min<int>(t.through, 3)) + " h" + std::to_string(std::min<int>(t.hit, 3)) +
                      " o" + std::to_string(std::min<int>(t.occluded, 3))];
        ++r2.by_label[LabelGroup(out.static_prior.label.empty() ? 0 : out.static_prior.label[k])];
      }
      PrintLoss("residue by detector state (prior point: voxel state, own sight lines capped at 3)", r2);
      // The same sight lines without the no-return rule (a pixel without a return counts nothing).
      std::vector<Eigen::Vector3f> origins;
      for (const auto& T : sm.T_map_scan) origins.push_back(T.translation().cast<float>());
      change::ScanViewParams vnr = pp.views;
      vnr.no_return_through = false;
      auto views_nr = change::BuildScanViews(sm.cloud_map.points, sm.cloud_map.scan_index, origins, vnr);
      auto unobserved_loss = [&](const std::vector<Eigen::Vector3f>& samples, const char* what) {
        Loss u2;
        for (const auto& p : samples) {
          if (t_life.AnyWithin(p, tau)) continue;
          uint32_t k;
          float e2;
          if (!t_sprior.Nearest(p, &k, &e2) || e2 > tau * tau) continue;
          const uint32_t v = ch->prior_grid.groups.index.Find(ToVoxelKey(out.static_prior.points[k], 1.0f / ch->prior_grid.voxel_size_m));
          if (v == VoxelMap::kEmpty) continue;
          ++u2.total;
          const change::SightTally t = sm.views.Look(out.static_prior.points[k], ch->prior_grid.normals[v]);
          const int t_nr = views_nr.ok() ? views_nr->Look(out.static_prior.points[k], ch->prior_grid.normals[v]).through : -1;
          ++u2.by_cause[std::string(sight[ch->prior_sight[v]]) + " t" + std::to_string(std::min<int>(t.through, 3)) +
                        " h" + std::to_string(std::min<int>(t.hit, 3)) + " o" + std::to_string(std::min<int>(t.occluded, 3)) +
                        " t-without-no-return " + std::to_string(std::min(t_nr, 3))];
          ++u2.by_label[LabelGroup(out.static_prior.label.empty() ? 0 : out.static_prior.label[k])];
        }
        PrintLoss(what, u2);
      };
      unobserved_loss(truth.prior_unobserved, "unobserved lost by voxel state and sight lines of the nearest prior point");
      if (ray_unobserved)
        unobserved_loss(*ray_unobserved, "unobserved (ray truth) lost by voxel state and sight lines of the nearest prior point");
      // Object completion: how much of what it erased still stands in epoch 1.
      KdTree3f t_whole(whole1.points);
      size_t completed_pts = 0, completed_standing = 0, standing_ground = 0;
      for (size_t v = 0; v < ch->prior_grid.size(); ++v) {
        if (ch->prior_sight[v] != 3) continue;
        for (uint32_t k = ch->prior_grid.groups.offsets[v]; k < ch->prior_grid.groups.offsets[v + 1]; ++k) {
          const uint32_t i = ch->prior_grid.groups.order[k];
          if (!ch->prior_point_removed[i]) continue;
          ++completed_pts;
          uint32_t j;
          float d2;
          if (!t_whole.Nearest(out.static_prior.points[i], &j, &d2) || d2 > tau * tau) continue;
          ++completed_standing;
          standing_ground += !whole1.label.empty() && semantic::IsGroundClass(whole1.label[j]);
        }
      }
      std::printf("object completion: %zu objects, %zu voxels, %zu points erased, %zu of them within tau of the "
                  "epoch's standing surface (%zu of these nearest to ground: a removed wall's foot)\n",
                  ch->objects_completed, ch->voxels_completed, completed_pts, completed_standing, standing_ground);
      int shown = 0;
      for (const auto& p : truth.removed_surface) {
        if (shown >= 6 || !t_life.AnyWithin(p, tau)) continue;
        const uint32_t v = ch->prior_grid.groups.index.Find(ToVoxelKey(p, 1.0f / ch->prior_grid.voxel_size_m));
        if (v == VoxelMap::kEmpty || ch->prior_sight[v] != 1) continue;
        ++shown;
        const Eigen::Vector3f n = ch->prior_grid.normals[v];
        std::printf("residue sample (%.1f %.1f %.1f) normal (%.2f %.2f %.2f) label %u\n", p.x(), p.y(), p.z(), n.x(), n.y(), n.z(),
                    out.static_prior.label.empty() ? 0u : unsigned(ch->prior_grid.labels[v]));
        for (size_t sc = 0; sc < sm.T_map_scan.size(); ++sc) {
          const Eigen::Vector3f o = sm.T_map_scan[sc].translation().cast<float>();
          const Eigen::Vector3f d = (p - o).normalized();
          const float r = (p - o).norm();
          float best = 1e9f, best_ang = 1e9f;
          for (size_t i = 0; i < sm.cloud_map.size(); ++i) {
            if (sm.cloud_map.scan_index[i] != sc) continue;
            const Eigen::Vector3f q = sm.cloud_map.points[i] - o;
            const float ang = std::acos(std::clamp(q.normalized().dot(d), -1.0f, 1.0f)) * 180.0f / float(M_PI);
            if (ang < best_ang) best_ang = ang, best = q.norm();
          }
          if (best_ang < 0.5f) std::printf("   scan %zu r %.2f nearest-dir return %.2f at %.2f deg, sin_inc %.2f\n", sc, r, best, best_ang, std::abs(d.dot(n)));
        }
      }
    }
  }
  // Ghosts: lifelong points far from the truth, by origin, class and map label.
  KdTree3f t_gt(gt1.points);
  Loss ghost;
  for (size_t j = 0; j < out.lifelong_map.size(); ++j) {
    if (t_gt.AnyWithin(out.lifelong_map.points[j], tau)) continue;
    ++ghost.total;
    uint32_t k;
    float e2;
    const bool from_prior = t_sprior.Nearest(out.lifelong_map.points[j], &k, &e2) && e2 == 0.0f;
    ++ghost.by_cause[std::string(from_prior ? "prior " : "session ") +
                     ChangeClassName(static_cast<ChangeClass>(out.lifelong_map.change[j]))];
    ++ghost.by_label[LabelGroup(out.lifelong_map.label.empty() ? 0 : out.lifelong_map.label[j])];
  }
  PrintLoss("ghost points", ghost);
  std::printf("lifelong point classes:");
  for (int c = 0; c < kNumChangeClasses; ++c)
    std::printf(" %s %zu", ChangeClassName(static_cast<ChangeClass>(c)), out.report.lifelong_point_counts[c]);
  std::printf("\ndelta point classes:");
  for (int c = 0; c < kNumChangeClasses; ++c)
    std::printf(" %s %zu", ChangeClassName(static_cast<ChangeClass>(c)), out.report.delta_point_counts[c]);
  std::printf("\nstatic prior %zu of %zu, static session %zu of %zu\n```\n", out.static_prior.size(), prior_raw.size(),
              out.static_session.size(), session_map.size());
}

int Quality(sim::SitePreset preset, bool quick, uint64_t seed, bool diagnose, bool image, bool ray_truth) {
  const auto t0 = Clock::now();
  sim::WorldParams wp;
  wp.preset = preset;
  wp.seed = seed;
  wp.num_epochs = 2;
  auto world = sim::GenerateWorld(wp);
  if (!world.ok()) return std::fprintf(stderr, "%s\n", world.status().ToString().c_str()), 1;
  sim::SessionParams sp;
  sp.num_scans = quick ? 16 : (preset == sim::SitePreset::kBlock ? 30 : 60);
  sp.scan_spacing_m = preset == sim::SitePreset::kBlock ? 2.0 : 4.0;
  // On the larger presets the automatic route placement rarely passes the structures that
  // change between epochs 0 and 1 (no removed/added truth at all): centre both sessions on the
  // route point nearest to the first such change (as eval_bench does), session 0 a quarter
  // length before it, session 1 a quarter after.
  double change_s = -1.0;
  if (preset != sim::SitePreset::kBlock) {
    for (const auto& chg : world->changes) {
      const sim::Object* obj = world->FindObject(chg.object_id);
      if (chg.epoch != 1 || !obj) continue;
      const int e = obj->ExistsIn(0) ? 0 : 1;
      const Eigen::Vector2d xy = world->ObjectPose(*obj, e, 0.0).translation().head<2>();
      double best = 1e300, acc = 0.0;
      const auto& rt = world->route_xy_m;
      for (size_t i = 0; i + 1 < rt.size(); ++i) {
        const Eigen::Vector2d d = rt[i + 1] - rt[i];
        const double len = d.norm();
        const double tt = len > 0 ? std::clamp((xy - rt[i]).dot(d) / (len * len), 0.0, 1.0) : 0.0;
        const double dist = (rt[i] + tt * d - xy).norm();
        if (dist < best) best = dist, change_s = acc + tt * len;
        acc += len;
      }
      break;
    }
  }
  const double route_length = sp.num_scans * sp.scan_spacing_m;
  if (change_s >= 0.0) sp.route_start_m = std::max(0.0, change_s - route_length / 2 - 0.25 * route_length);
  sp.seed = 21 + 1000 * (seed - 7);
  sp.epoch = 0;
  auto s0 = sim::SimulateSession(*world, sp);
  sp.epoch = 1;
  sp.seed = 22 + 1000 * (seed - 7);
  if (change_s >= 0.0) sp.route_start_m = std::max(0.0, change_s - route_length / 2 + 0.25 * route_length);
  auto s1 = sim::SimulateSession(*world, sp);
  if (!s0.ok() || !s1.ok()) return std::fprintf(stderr, "simulation failed\n"), 1;
  sim::SurfaceParams surf;
  surf.spacing_m = 0.2;
  surf.max_positions = 16;
  const sim::SurfaceSamples g0 = sim::StaticSurface(*world, 0, surf, {&*s0});
  const PointCloud prior = g0.cloud.Filter(g0.observable);
  const sim::SurfaceSamples g1 = sim::StaticSurface(*world, 1, surf, {&*s0, &*s1});
  const PointCloud gt1 = g1.cloud.Filter(g1.observable);
  eval::ChangeTruth truth, truth_e1;
  RayTruth ray;
  double ray_setup_s = 0;
  const sim::SurfaceChange ch = sim::ChangedSurface(*world, 0, 1, surf);
  {
    const sim::SurfaceSamples g1s = sim::StaticSurface(*world, 1, surf, {&*s1});
    const sim::SurfaceSamples g0s = sim::StaticSurface(*world, 0, surf, {&*s1});
    const PointCloud seen1 = g1s.cloud.Filter(g1s.observable), seen0 = g0s.cloud.Filter(g0s.observable);
    KdTree3f t1(seen1.points), t0s(seen0.points);
    for (const auto& p : ch.added.points)
      if (t1.AnyWithin(p, 0.2f)) truth.added_surface.push_back(p);
    for (const auto& p : ch.removed.points)
      if (t0s.AnyWithin(p, 0.2f)) truth.removed_surface.push_back(p);
    for (size_t i = 0; i < g0s.cloud.size(); ++i)
      if (!g0s.observable[i] && g0.observable[i]) truth.prior_unobserved.push_back(g0s.cloud.points[i]);
    // The same two truths with the session's line of sight in ITS epoch's scene (epoch 1): the
    // flags above come from epoch 0's scene, where a demolished building still hides its own
    // back wall and an extension does not yet hide the wall it covers. removed_visible: removed
    // samples some session position could see through in epoch 1; prior_unobserved_e1: prior
    // samples no session position could see in epoch 1 (evaluated for the flags above and for
    // samples within 10 m of a change, where epoch 1's visibility can differ).
    const sim::EpochScene scene1(*world, 1);
    const sim::LidarParams lidar;
    const double up = lidar.FovUpDeg() * M_PI / 180.0, down = lidar.FovDownDeg() * M_PI / 180.0;
    std::vector<Eigen::Vector3d> pos = s1->SensorPositionsMap();
    if (pos.size() > 16) {
      std::vector<Eigen::Vector3d> sub;
      for (int k = 0; k < 16; ++k) sub.push_back(pos[k * (pos.size() - 1) / 15]);
      pos = sub;
    }
    auto visible1 = [&](const Eigen::Vector3f& pf) {
      const Eigen::Vector3d p = pf.cast<double>();
      for (const auto& o : pos) {
        const Eigen::Vector3d d = p - o;
        const double r = d.norm();
        if (r < lidar.min_range_m || r > lidar.max_range_m) continue;
        const double el = std::asin(d.z() / r);
        if (el > std::abs(up) || el < -std::abs(down)) continue;
        const auto hit = scene1.Cast(o, d / r, r);
        if (!hit || hit->range_m >= r - surf.los_tolerance_m) return true;
      }
      return false;
    };
    for (const auto& p : truth.removed_surface)
      if (visible1(p)) truth_e1.removed_surface.push_back(p);
    truth_e1.added_surface = truth.added_surface;
    PointCloud changed = ch.removed;
    changed.Append(ch.added);
    KdTree3f t_removed(ch.removed.points), t_changed(changed.points);
    for (size_t i = 0; i < g0s.cloud.size(); ++i) {
      if (!g0.observable[i]) continue;
      const Eigen::Vector3f& p = g0s.cloud.points[i];
      if (t_removed.AnyWithin(p, 0.05f)) continue;  // judged by removed_residue
      if (g0s.observable[i] && !t_changed.AnyWithin(p, 10.0f)) continue;
      if (!visible1(p)) truth_e1.prior_unobserved.push_back(p);
    }
    if (ray_truth) {
      const auto tr = Clock::now();
      const BeamImages b0 = CastBeams(*world, *s0), b1 = CastBeams(*world, *s1);
      const auto h0 = RaySight(b0, gt1.points), h1 = RaySight(b1, gt1.points);
      std::vector<uint8_t> keep(gt1.size(), 0);
      for (size_t i = 0; i < keep.size(); ++i) keep[i] = ((h0[i] | h1[i]) & kSightHit) != 0;
      ray.gt = gt1.Filter(keep);
      ray.whole = &g1.cloud;
      const auto ha = RaySight(b1, truth.added_surface);
      for (size_t i = 0; i < ha.size(); ++i)
        if (ha[i] & kSightHit) ray.change.added_surface.push_back(truth.added_surface[i]);
      const auto hr = RaySight(b1, truth.removed_surface);
      for (size_t i = 0; i < hr.size(); ++i)
        if (hr[i] & kSightThrough) ray.change.removed_surface.push_back(truth.removed_surface[i]);
      const auto hp = RaySight(b1, prior.points);
      KdTree3f t_whole1(g1.cloud.points);
      for (size_t i = 0; i < hp.size(); ++i) {
        if (hp[i] || t_removed.AnyWithin(prior.points[i], 0.05f)) continue;
        ray.unobserved_any.prior_unobserved.push_back(prior.points[i]);
        if (t_whole1.AnyWithin(prior.points[i], 0.05f)) ray.change.prior_unobserved.push_back(prior.points[i]);
      }
      ray_setup_s = Since(tr);
    }
  }
  const double setup_s = Since(t0);

  // Session as the pipeline sees it: scans in the session frame with drifted poses.
  pipeline::MapInput session;
  session.single_map = false;
  session.initial_guess = s1->initial_guess;
  session.T_frame_scan = s1->T_session_scan;
  session.scan_times_s = s1->times_s;
  for (size_t i = 0; i < s1->scans.size(); ++i) {
    PointCloud sc = s1->scans[i];
    sc.scan_index.assign(sc.size(), static_cast<uint32_t>(i));
    TransformInPlace(sc, s1->T_session_scan[i]);
    session.cloud.Append(sc);
  }
  session.points_read = session.cloud.size();
  const pipeline::MapInput prior_in = pipeline::MapInputFromCloud(prior, "epoch0-survey");

  std::printf("\n## change (issue 7): %s epoch 0 -> 1, world seed %llu\n\n", sim::SitePresetName(preset),
              static_cast<unsigned long long>(seed));
  std::printf("Prior: epoch 0's static surface observable by its session (survey-grade, 0.2 m samples, %zu points); "
              "session: epoch 1, %zu scans, %zu points, noisy guess; truth setup %.1f s.\n\n",
              prior.size(), s1->scans.size(), session.cloud.size(), setup_s);
  std::vector<Row> rows;
  pipeline::ProcessOutput voxel_out;
  std::optional<pipeline::SessionMap> voxel_sm;  // the voxel run's session map (ablation, --diagnose)
  pipeline::ProcessParams voxel_pp;
  for (auto det : {pipeline::Detector::kVoxel, pipeline::Detector::kImage}) {
    if (det == pipeline::Detector::kImage && !image) continue;
    pipeline::ProcessParams pp;
    pp.detector = det;
    pp.align.prefilter_voxel_m = g_align_prefilter_m;
    pp.align.full_resolution_fine = g_align_full_res;
    if (g_align_full_res_cap >= 0) pp.align.full_resolution_max_source_points = g_align_full_res_cap;
    if (g_true_pose) pp.T_map_session = s1->T_map_session;
    if (g_no_return_range_m > 0) pp.views.no_return_range_m = pp.rays.no_return_range_m = g_no_return_range_m;
    if (g_through_radius_m >= 0) pp.views.through_radius_m = g_through_radius_m;
    if (g_emerging_behind_m >= 0) pp.voxel.emerging_behind_m = g_emerging_behind_m;
    if (g_guard_bins >= 0) pp.views.no_return_guard_bins = g_guard_bins;
    // The map's timeline: the prior is epoch 0's survey, the session starts an epoch later.
    pp.prior_time_s = 0.0;
    pp.session_start_s = wp.days_between_epochs * 86400.0;
    const auto t = Clock::now();
    auto out = pipeline::RunProcess(prior_in, session, pp);
    if (!out.ok()) {
      std::printf("process (%s) failed: %s\n", pipeline::DetectorName(det), out.status().ToString().c_str());
      if (auto a = pipeline::AlignStage(prior_in, session, pp); a.ok())
        std::printf("alignment (path %s): error %.3f m / %.3f deg against the truth, inlier ratio %.3f, structure "
                    "inlier ratio %.3f, overlap %.3f, RMSE %.3f m\n", a->path.c_str(),
                    TranslationError(a->T_map_session, s1->T_map_session),
                    RotationErrorDeg(a->T_map_session, s1->T_map_session), a->inlier_ratio,
                    a->structure_inlier_ratio, a->overlap, a->rmse_m);
      return 1;
    }
    const auto& rep = out->report;
    std::printf("process, %s detector: %.1f s total, align %s (error %.3f m, %.3f deg), peak RSS %.0f MB\n\n",
                pipeline::DetectorName(det), Since(t), rep.alignment.path.c_str(),
                TranslationError(rep.T_map_session, s1->T_map_session),
                RotationErrorDeg(rep.T_map_session, s1->T_map_session), rep.peak_rss_bytes / 1e6);
    std::printf("| stage | s | points/s |\n|---|---|---|\n");
    for (const auto& st : rep.timings) std::printf("| %s | %.2f | %.3g |\n", st.stage.c_str(), st.seconds, st.points_per_s);
    std::printf("\nCAR %.4f; lifelong %zu points, delta %zu points\n\n", rep.change_area_ratio, rep.lifelong_points,
                rep.delta_points);
    rows.push_back(Evaluate(std::string("mapkeep (") + pipeline::DetectorName(det) + ")", out->lifelong_map, gt1, truth, truth_e1, ray, true));
    if (det == pipeline::Detector::kVoxel) {
      voxel_out = std::move(out).value();
      // Ablation on the same static maps: the voxel detector without object completion.
      auto sm = pipeline::BuildSessionMap(session, voxel_out.report.T_map_session, pp);
      pipeline::ProcessParams off = pp;
      off.voxel.complete_objects = false;
      if (!sm.ok()) return std::printf("ablation failed: %s\n", sm.status().ToString().c_str()), 1;
      // Both variants timed again back to back (the pipeline's own first run pays page faults).
      const auto t_on = Clock::now();
      auto ch_on = pipeline::ChangeAndUpdateStage(voxel_out.static_prior, voxel_out.static_session, *sm, pp);
      const double on_s = Since(t_on);
      const auto t_off = Clock::now();
      auto ch_off = pipeline::ChangeAndUpdateStage(voxel_out.static_prior, voxel_out.static_session, *sm, off);
      const double off_s = Since(t_off);
      if (!ch_off.ok() || !ch_on.ok()) return std::printf("ablation failed\n"), 1;
      std::printf("object completion: %zu objects, %zu voxels; changed voxels without sight %zu; change+update "
                  "re-run %.2f s, without completion %.2f s\n\n", voxel_out.report.objects_completed,
                  voxel_out.report.voxels_completed, voxel_out.report.changed_without_sight, on_s, off_s);
      rows.push_back(Evaluate("mapkeep (voxel), no object completion", ch_off->lifelong_map, gt1, truth, truth_e1, ray, true));
      voxel_sm = std::move(sm).value();
      voxel_pp = pp;
    }
  }
  // Baselines on the same inputs: the session map in the map frame (true-aligned by mapkeep's
  // estimate), raw (union / replace) as LT-mapper's input is a session map.
  PointCloud session_map = Transformed(session.cloud, voxel_out.report.T_map_session);
  bench::ObservedRegion region;
  for (const auto& p : s1->SensorPositionsMap()) region.sensor_positions.push_back(p.cast<float>());
  region.range_m = 30.0f;
  if (diagnose)
    Diagnose(voxel_out, prior, session_map, gt1, g1.cloud, truth_e1, *voxel_sm, voxel_pp,
             ray_truth ? &ray.change.prior_unobserved : nullptr);
  for (const auto& b : {bench::UnionBaseline(prior, session_map), bench::ReplaceBaseline(prior, session_map),
                        bench::SetDifferenceBaseline(prior, session_map, region),
                        bench::OctreeChangeBaseline(prior, session_map, region, 0.2f)})
    rows.push_back(Evaluate(b.name + " (" + std::to_string(b.seconds).substr(0, 5) + " s)", b.map, gt1, truth, truth_e1, ray, true));
  if (ray_truth) {
    // What a perfect detector could reach under "a session never erases what it did not see":
    // the prior less exactly the removed surface a session beam went through (sample-level),
    // plus the session points that lie on epoch 1's true static surface (perfect persistence).
    // Its ghost_ratio is about the floor the unobserved_kept = 1.0 rule leaves (removed
    // structure no beam looked at); its residue is not a floor (a method that erases whole
    // voxels also takes the unseen samples between the seen ones).
    // The object-level oracle erases all of a changed object's removed surface once a session
    // beam went through any of it (what reasoning about whole objects could reach).
    const auto t = Clock::now();
    KdTree3f seen_removed(ray.change.removed_surface), static1(g1.cloud.points);
    std::vector<Eigen::Vector3f> seen_objects_removed;
    {
      std::set<uint32_t> seen;
      for (size_t i = 0; i < ch.removed.size(); ++i)
        if (seen_removed.AnyWithin(ch.removed.points[i], 0.01f)) seen.insert(ch.removed.instance[i]);
      for (size_t i = 0; i < ch.removed.size(); ++i)
        if (seen.count(ch.removed.instance[i])) seen_objects_removed.push_back(ch.removed.points[i]);
    }
    KdTree3f object_removed(seen_objects_removed);
    PointCloud sample_oracle, object_oracle;
    for (const auto& p : session_map.points)
      if (static1.AnyWithin(p, 0.2f)) sample_oracle.points.push_back(p);
    object_oracle = sample_oracle;
    for (const auto& p : prior.points) {
      if (!seen_removed.AnyWithin(p, 0.05f)) sample_oracle.points.push_back(p);
      if (!object_removed.AnyWithin(p, 0.05f)) object_oracle.points.push_back(p);
    }
    const std::string secs = " (" + std::to_string(Since(t)).substr(0, 5) + " s)";
    rows.push_back(Evaluate("oracle, sample-level" + secs, sample_oracle, gt1, truth, truth_e1, ray, true));
    rows.push_back(Evaluate("oracle, object-level" + secs, object_oracle, gt1, truth, truth_e1, ray, true));
  }
  std::printf("Plain metrics (METRICS.md 2, 4; tau 0.2 m; G = epoch 1 static surface observable by either session):\n\n");
  std::printf("| map | points | coverage | ghost_ratio | removed_residue | added_coverage | unobserved_kept | "
              "removed_residue (e1 sight) | unobserved_kept (e1 sight) |\n|---|---|---|---|---|---|---|---|---|\n");
  for (const auto& r : rows)
    std::printf("| %s | %zu | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f |\n", r.name.c_str(), r.points, r.coverage,
                r.ghost, r.residue, r.added, r.unobserved, r.residue_e1, r.unobserved_e1);
  std::printf("\nTruth samples: removed %zu (e1 sight %zu), added %zu, prior unobserved %zu (e1 sight %zu). "
              "\"e1 sight\": visibility from the session's positions in epoch 1's scene (the session's own epoch) "
              "instead of epoch 0's.\n\n",
              truth.removed_surface.size(), truth_e1.removed_surface.size(), truth.added_surface.size(),
              truth.prior_unobserved.size(), truth_e1.prior_unobserved.size());
  if (ray_truth) {
    std::printf("Ray-sampled truth (the sessions' actual beams, cast noise-free; a sample is hit / seen through when "
                "a beam ends within / passes beyond %.1f m of it; %.1f s): G %zu of %zu samples, removed %zu, added %zu, "
                "prior unobserved %zu (surface unchanged in epoch 1: the same sample in its whole static surface; "
                "%zu with those within 0.4 m of it but not on it, column \"(any)\"). ghost_ratio as above (against the whole observable G); ghost (whole) against "
                "epoch 1's whole static surface, observable or not (a real surface no session can see is no remnant).\n\n",
                kRaySampleRadius, ray_setup_s, ray.gt.size(), gt1.size(), ray.change.removed_surface.size(),
                ray.change.added_surface.size(), ray.change.prior_unobserved.size(),
                ray.unobserved_any.prior_unobserved.size());
    std::printf("| map | coverage | ghost_ratio | ghost (whole) | removed_residue | added_coverage | unobserved_kept | "
                "unobserved_kept (any) |\n|---|---|---|---|---|---|---|---|\n");
    for (const auto& r : rows)
      std::printf("| %s | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f |\n", r.name.c_str(), r.coverage_r, r.ghost,
                  r.ghost_w, r.residue_r, r.added_r, r.unobserved_r, r.unobserved_r_any);
    std::printf("\n");
  }
  std::printf("\nMapEval-compatible (METRICS.md 1; 0.05 m downsampling, no registration, tau 0.2 m):\n\n");
  std::printf("| map | AC (m) | COM | CD (m) | MME | AWD (m) |\n|---|---|---|---|---|---|\n");
  for (const auto& r : rows)
    std::printf("| %s | %.4f | %.4f | %.4f | %.3f | %.4f |\n", r.name.c_str(), r.ac, r.com, r.cd, r.mme, r.awd);
  return 0;
}

// Two synthetic static maps of ~n points each: ground with relief + boxes; the session lost 10%
// of the boxes and gained as many.
void SyntheticPair(size_t n, PointCloud& prior, PointCloud& session) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  const float extent = 400.0f;
  struct B { Eigen::Vector3f lo, hi; };
  std::vector<B> boxes, gone, fresh;
  for (int i = 0; i < 600; ++i) {
    const Eigen::Vector3f c(u(rng) * extent, u(rng) * extent, 0);
    const Eigen::Vector3f h(2 + 6 * u(rng), 2 + 6 * u(rng), 2 + 10 * u(rng));
    B b{c - Eigen::Vector3f(h.x(), h.y(), 0), c + h};
    (i % 10 == 0 ? gone : i % 10 == 1 ? fresh : boxes).push_back(b);
  }
  auto fill = [&](PointCloud& c, const std::vector<B>& bs, uint32_t seed) {
    std::mt19937 r(seed);
    std::uniform_real_distribution<float> v(0.0f, 1.0f);
    std::normal_distribution<float> noise(0.0f, 0.02f);
    c.points.reserve(n);
    c.label.reserve(n);
    const size_t ground = n * 6 / 10;
    for (size_t i = 0; i < ground; ++i) {
      const float x = v(r) * extent, y = v(r) * extent;
      c.points.emplace_back(x, y, 0.5f * std::sin(x * 0.02f) * std::cos(y * 0.03f) + noise(r));
      c.label.push_back(40);
    }
    const size_t per_box = (n - ground) / bs.size();
    for (const auto& b : bs)
      for (size_t k = 0; k < per_box; ++k) {
        Eigen::Vector3f p(b.lo.x() + v(r) * (b.hi.x() - b.lo.x()), b.lo.y() + v(r) * (b.hi.y() - b.lo.y()),
                          v(r) * b.hi.z());
        const int face = static_cast<int>(v(r) * 5);
        if (face == 0) p.x() = b.lo.x(); else if (face == 1) p.x() = b.hi.x();
        else if (face == 2) p.y() = b.lo.y(); else if (face == 3) p.y() = b.hi.y(); else p.z() = b.hi.z();
        c.points.push_back(p + Eigen::Vector3f(noise(r), noise(r), noise(r)));
        c.label.push_back(50);
      }
  };
  std::vector<B> pb = boxes, sb = boxes;
  pb.insert(pb.end(), gone.begin(), gone.end());
  sb.insert(sb.end(), fresh.begin(), fresh.end());
  fill(prior, pb, 5);
  fill(session, sb, 6);
}

int Speed(size_t n) {
  PointCloud prior, session;
  auto t = Clock::now();
  SyntheticPair(n, prior, session);
  std::printf("\n## change (issue 7): speed on two synthetic static maps\n\n");
  std::printf("%zu + %zu points (400 m x 400 m ground + 600 boxes, 10%% removed, 10%% added), generated in %.1f s; "
              "observed region: everywhere (detector cost only). Debian 12 VM, 2 cores, 24 GiB.\n\n",
              prior.size(), session.size(), Since(t));
  std::printf("| method | s | points/s (both maps) | obsolete | emerging |\n|---|---|---|---|---|\n");
  const double total = double(prior.size() + session.size());
  const auto every = change::ObservedRegion::Everywhere();
  change::VoxelChangeParams vp;
  vp.voxel_size_m = 0.5f;
  t = Clock::now();
  auto vc = change::DetectVoxelChanges(prior, session, every, every, vp);
  const double tv_detect = Since(t);
  if (!vc.ok()) return std::fprintf(stderr, "%s\n", vc.status().ToString().c_str()), 1;
  auto vu = change::UpdateMap(prior, session, *vc, vp);
  const double tv = Since(t);
  std::printf("| mapkeep voxel 0.5 m (detect) | %.2f | %.3g | %zu vox | %zu vox |\n", tv_detect, total / tv_detect,
              vc->prior_voxel_counts[size_t(ChangeClass::kObsolete)], vc->session_voxel_counts[size_t(ChangeClass::kEmerging)]);
  std::printf("| mapkeep voxel 0.5 m (detect + update) | %.2f | %.3g | %zu pts | %zu pts |\n", tv, total / tv,
              vu.ok() ? vu->delta_point_counts[size_t(ChangeClass::kObsolete)] : 0,
              vu.ok() ? vu->delta_point_counts[size_t(ChangeClass::kEmerging)] : 0);
  vc = Status::Internal("freed");
  vu = Status::Internal("freed");
  change::ImageChangeParams ip;
  ip.resolution_m = 0.25;
  t = Clock::now();
  auto ic = change::DetectImageChanges(prior, session, every, every, ip);
  const double ti = Since(t);
  if (ic.ok()) {
    size_t ob = 0, em = 0;
    for (uint8_t c : ic->prior_class) ob += c == uint8_t(ChangeClass::kObsolete);
    for (uint8_t c : ic->session_class) em += c == uint8_t(ChangeClass::kEmerging);
    std::printf("| mapkeep image 0.25 m px (detect + back-projection) | %.2f | %.3g | %zu pts | %zu pts |\n", ti, total / ti, ob, em);
  }
  ic = Status::Internal("freed");
  bench::ObservedRegion region;
  region.sensor_positions = {{200, 200, 0}};
  region.range_m = 1e6f;
  t = Clock::now();
  const bench::BaselineOutput oc = bench::OctreeChangeBaseline(prior, session, region, 0.5f);
  const double to = Since(t);
  std::printf("| PCL OctreePointCloudChangeDetector 0.5 m, both ways | %.2f | %.3g | %zu pts | %zu pts |\n", to,
              total / to, oc.removed.size(), oc.added.size());
  t = Clock::now();
  const bench::BaselineOutput oc1 = bench::OctreeChangeBaseline(prior, session, region, 0.1f);
  const double to1 = Since(t);
  std::printf("| PCL OctreePointCloudChangeDetector 0.1 m, both ways | %.2f | %.3g | %zu pts | %zu pts |\n", to1,
              total / to1, oc1.removed.size(), oc1.added.size());
  std::printf("\nRatios in this run: PCL octree 0.5 m / mapkeep voxel = %.1fx; mapkeep voxel / image = %.1fx.\n"
              "Peak RSS %.0f MB.\n",
              to / tv, tv / ti, pipeline::PeakRssBytes() / 1e6);
  return 0;
}

}  // namespace
}  // namespace mapkeep

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // partial sections survive a crash or a timeout
  bool quick = false, speed = true, quality = true, diagnose = false, image = true, ray_truth = true;
  std::vector<uint64_t> seeds;
  size_t n = 10'000'000;
  mapkeep::sim::SitePreset preset = mapkeep::sim::SitePreset::kCampus;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--quick") quick = true;
    else if (a == "--no-speed") speed = false;
    else if (a == "--no-quality") quality = false;
    else if (a == "--diagnose") diagnose = true;
    else if (a == "--no-ray-truth") ray_truth = false;
    else if (a == "--no-return-range" && i + 1 < argc) mapkeep::g_no_return_range_m = std::stof(argv[++i]);
    else if (a == "--align-prefilter" && i + 1 < argc) mapkeep::g_align_prefilter_m = std::stof(argv[++i]);
    else if (a == "--through-radius" && i + 1 < argc) mapkeep::g_through_radius_m = std::stof(argv[++i]);
    else if (a == "--emerging-behind" && i + 1 < argc) mapkeep::g_emerging_behind_m = std::stof(argv[++i]);
    else if (a == "--guard-bins" && i + 1 < argc) mapkeep::g_guard_bins = std::stoi(argv[++i]);
    else if (a == "--true-pose") mapkeep::g_true_pose = true;
    else if (a == "--align-no-full-res") mapkeep::g_align_full_res = false;
    else if (a == "--align-full-res-cap" && i + 1 < argc) mapkeep::g_align_full_res_cap = std::stoi(argv[++i]);
    else if (a == "--no-image") image = false;
    else if (a == "--seed" && i + 1 < argc) seeds.push_back(std::stoull(argv[++i]));
    else if (a == "--speed-points" && i + 1 < argc) n = std::stoull(argv[++i]);
    else if (a == "--preset" && i + 1 < argc) {
      auto p = mapkeep::sim::ParseSitePreset(argv[++i]);
      if (!p.ok()) return std::fprintf(stderr, "%s\n", p.status().ToString().c_str()), 2;
      preset = *p;
    } else {
      std::fprintf(stderr, "usage: change_bench [--quick] [--preset block|campus|district] [--speed-points N] "
                           "[--no-speed] [--no-quality] [--seed S]... [--diagnose] [--no-image] [--no-ray-truth] "
                           "[--no-return-range M] [--align-prefilter M] [--align-no-full-res] [--align-full-res-cap N] [--true-pose] "
                           "[--through-radius M] [--guard-bins N]\n");
      return 2;
    }
  }
  if (quick) {
    preset = mapkeep::sim::SitePreset::kBlock;
    n = std::min<size_t>(n, 1'000'000);
  }
  int rc = 0;
  if (seeds.empty()) seeds.push_back(7);
  if (quality)
    for (uint64_t seed : seeds) rc |= mapkeep::Quality(preset, quick, seed, diagnose, image, ray_truth);
  if (speed) rc |= mapkeep::Speed(n);
  return rc;
}
