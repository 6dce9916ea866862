// mapkeep evaluate: the metrics of docs/metrics.md on files (map quality, states, changes,
// alignment). All computation is in core/eval; this file reads inputs and prints results.

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <optional>
#include <fstream>
#include <functional>
#include <iostream>
#include <memory>
#include <sstream>

#include "client/cli.h"
#include "client/map_source.h"
#include "core/common/kdtree.h"
#include "core/common/transform.h"
#include "core/eval/metrics.h"
#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "core/render/bev_render.h"

namespace mapkeep::cli {
namespace {

namespace fs = std::filesystem;

constexpr const char* kHelpFooter = R"(Modes (exactly one):
  --gt G                 map quality of --map E against G
  --states SESSION_DIR   removal of dynamic / quasi-static points (session gt/states)
  --changes EPOCH_DIR    change detection against a simulated epoch's gt/
  --align FILE           T_map_session of a report (JSON) or matrix file vs --gt-transform

Map quality (docs/metrics.md section 1, MapEval-compatible; both maps downsampled at --voxel, E registered
to G by GICP unless --no-register; tau = --tau, plus 0.1 and 0.05):
  C          correspondences: e in E with nn(e, G) <= 1.0 m, d_i their distances
  AC_tau     sqrt(sum_{i in C, d_i <= tau} d_i^2 / |C|)         accuracy, m (lower is better)
  COM_tau    |{i in C : d_i <= tau}| / |E|                       MapEval "completeness" (inlier
             ratio of E)
  CD         mean_e nn(e, G) + mean_g nn(g, E)                   Chamfer distance, m
  MME        mean of 0.5 ln(2 pi e det Sigma_e) over points with >= 10 neighbours in 0.1 m
             (MapEval's 2*pi*e, not (2*pi*e)^3); on E alone, lower is crisper
  AWD        mean over 3 m voxels with >= 100 points of both maps of the Gaussians' W2, m
             (covariances divided once by n-1; MapEval divides three times)
  SCS        mean over voxels of std/mean of W within +-5 voxels (spatial consistency)
Plain (docs/metrics.md section 2):
  coverage_tau     |{g : nn(g, E) <= tau}| / |G|   (completeness of the true surface)
  ghost_ratio_tau  |{e : nn(e, G) > tau}| / |E|    (remnants, misalignment)
  RMSE_tau         RMSE of nn(e, G) over e with nn <= tau, m
States (docs/metrics.md section 3; a point is kept when --map has a point within --r-keep):
  SA kept static / static; QA removed quasi-static / quasi-static; DA removed dynamic /
  dynamic; DA_all over quasi-static + dynamic; AA = sqrt(SA DA_all); HA = 2 SA DA_all/(SA+DA_all)
Changes (docs/metrics.md section 4; EPOCH_DIR/gt/{removed_surface,added_surface,static_map}.ply):
  removed_residue  share of the removed surface within tau of the map (lower is better)
  added_coverage   share of the added surface within tau of the map
  unobserved_kept  share of prior static points outside the session's observed region still
                   in the map (must be 1.0); uses --prior when given, else --prior-gt flags
  confusion        of the five change classes, when the map has a `change` field
  with --delta D (the delta map of `process`):
  delta_precision  share of delta points within tau of the removed or added surface (all samples)
  delta_recall     share of the added surface the session could observe (nearest static_map
                   sample observable) within tau of a delta point; also of the removed surface
Alignment (docs/metrics.md section 5): translation error |t_est - t_gt| (m), rotation error
  angle(R_est^T R_gt) (deg); success < 0.2 m and 1 deg, tight < 0.05 m and 0.2 deg.
See docs/metrics.md for the exact definitions and the differences from MapEval's code.)";

struct Opts {
  std::string map, gt, states, changes, align, gt_transform, render, prior, prior_gt, delta;
  float tau_m = 0.2f;
  float voxel_m = 0.01f;
  float r_keep_m = 0.1f;
  bool no_register = false, no_mme = false, no_awd = false;
  size_t mme_max_points = 0;
  int threads = 0;
};

std::string Fmt(double v, int prec = 4) {
  std::ostringstream os;
  os.setf(std::ios::fixed);
  os.precision(prec);
  os << v;
  return os.str();
}

std::vector<float> Taus(float tau) {
  std::vector<float> t = {tau};
  for (float x : {0.1f, 0.05f})
    if (std::fabs(x - tau) > 1e-6f) t.push_back(x);
  return t;
}

Result<PointCloud> Load(const std::string& path, const std::string& what) {
  if (path.empty()) return Status::InvalidArgument(what + ": no file given");
  auto c = io::ReadCloud(path);
  if (!c.ok()) return c.status().WithContext(what);
  return c;
}

// ---- matrices: report JSON ("T_map_session": 16 numbers, anywhere) or plain text 12/16 ----
const nlohmann::json* FindKey(const nlohmann::json& j, const std::string& key) {
  if (j.is_object()) {
    auto it = j.find(key);
    if (it != j.end()) return &*it;
    for (const auto& [k, v] : j.items()) {
      (void)k;
      if (const auto* f = FindKey(v, key)) return f;
    }
  } else if (j.is_array()) {
    for (const auto& v : j)
      if (const auto* f = FindKey(v, key)) return f;
  }
  return nullptr;
}

Result<Isometry3d> ReadTransformFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return Status::NotFound(path + ": cannot open");
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string text = ss.str();
  std::vector<double> v;
  if (text.find('{') != std::string::npos) {
    nlohmann::json j;
    try {
      j = nlohmann::json::parse(text);
    } catch (const std::exception& e) {
      return Status::InvalidArgument(path + ": not valid JSON: " + e.what());
    }
    const nlohmann::json* m = FindKey(j, "T_map_session");
    if (!m) return Status::InvalidArgument(path + ": no \"T_map_session\" in the JSON");
    if (m->is_array() && !m->empty() && (*m)[0].is_array()) {
      for (const auto& row : *m)
        for (const auto& x : row) v.push_back(x.get<double>());
    } else if (m->is_array()) {
      for (const auto& x : *m) v.push_back(x.get<double>());
    }
  } else {
    std::istringstream is(text);
    double x;
    while (is >> x) v.push_back(x);
    if (!is.eof()) return Status::InvalidArgument(path + ": not a list of numbers");
  }
  if (v.size() == 16) return FromRowMajor16(v.data(), path);
  if (v.size() == 12) return FromRowMajor12(v.data(), path);
  return Status::InvalidArgument(path + ": expected 12 or 16 numbers, found " +
                                 std::to_string(v.size()));
}

// ---- one uchar-like vertex property of a PLY file (the readers skip unknown fields) ----
Result<std::vector<uint8_t>> ReadPlyVertexFlag(const std::string& path, const std::string& name) {
  auto bytes = io::ReadFileBytes(path);
  if (!bytes.ok()) return bytes.status();
  const std::vector<uint8_t>& b = *bytes;
  const std::string head(reinterpret_cast<const char*>(b.data()),
                         std::min<size_t>(b.size(), 65536));
  const size_t end = head.find("end_header");
  if (head.rfind("ply", 0) != 0 || end == std::string::npos)
    return Status::InvalidArgument(path + ": not a PLY file");
  size_t data = head.find('\n', end);
  if (data == std::string::npos) return Status::InvalidArgument(path + ": truncated header");
  ++data;
  std::istringstream hs(head.substr(0, end));
  std::string line, format;
  size_t count = 0, stride = 0, offset = 0, target_size = 0;
  std::string target_type;
  bool in_vertex = false, seen_vertex = false;
  auto type_size = [](const std::string& t) -> size_t {
    if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
    if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
    if (t == "int" || t == "uint" || t == "int32" || t == "uint32" || t == "float" || t == "float32") return 4;
    if (t == "double" || t == "float64") return 8;
    return 0;
  };
  while (std::getline(hs, line)) {
    std::istringstream ls(line);
    std::string kw;
    ls >> kw;
    if (kw == "format") {
      ls >> format;
    } else if (kw == "element") {
      std::string el;
      ls >> el;
      if (seen_vertex && in_vertex) in_vertex = false;
      if (el == "vertex") {
        ls >> count;
        in_vertex = seen_vertex = true;
      } else if (!seen_vertex) {
        return Status::Unsupported(path + ": elements before 'vertex' are not supported here");
      }
    } else if (kw == "property" && in_vertex) {
      std::string type, pname;
      ls >> type >> pname;
      if (type == "list") return Status::Unsupported(path + ": list property in vertex");
      const size_t sz = type_size(type);
      if (sz == 0) return Status::InvalidArgument(path + ": unknown PLY type '" + type + "'");
      if (pname == name) offset = stride, target_size = sz, target_type = type;
      stride += sz;
    }
  }
  if (!seen_vertex) return Status::InvalidArgument(path + ": no vertex element");
  if (target_size == 0) return Status::InvalidArgument(path + ": no vertex property '" + name + "'");
  std::vector<uint8_t> out(count, 0);
  if (format == "ascii") {
    std::istringstream ds(std::string(reinterpret_cast<const char*>(b.data() + data), b.size() - data));
    size_t column = 0;
    {
      std::istringstream hs2(head.substr(0, end));
      size_t col = 0;
      bool vtx = false;
      while (std::getline(hs2, line)) {
        std::istringstream ls(line);
        std::string kw, type, pname;
        ls >> kw;
        if (kw == "element") vtx = line.find("vertex") != std::string::npos;
        if (kw == "property" && vtx) {
          ls >> type >> pname;
          if (pname == name) column = col;
          ++col;
        }
      }
    }
    for (size_t i = 0; i < count; ++i) {
      if (!std::getline(ds, line)) return Status::InvalidArgument(path + ": truncated at vertex " + std::to_string(i));
      std::istringstream ls(line);
      double x = 0;
      for (size_t c = 0; c <= column; ++c) ls >> x;
      out[i] = x != 0.0;
    }
    return out;
  }
  const bool big = format == "binary_big_endian";
  if (!big && format != "binary_little_endian")
    return Status::InvalidArgument(path + ": unknown PLY format '" + format + "'");
  if (b.size() < data + count * stride)
    return Status::InvalidArgument(path + ": " + std::to_string(b.size() - data) + " data bytes for " +
                                   std::to_string(count) + " vertices of " + std::to_string(stride));
  for (size_t i = 0; i < count; ++i) {
    uint8_t raw[8];
    const uint8_t* p = b.data() + data + i * stride + offset;
    for (size_t k = 0; k < target_size; ++k) raw[k] = big ? p[target_size - 1 - k] : p[k];
    double v = 0.0;
    if (target_type == "float" || target_type == "float32") {
      float f;
      std::memcpy(&f, raw, 4);
      v = f;
    } else if (target_type == "double" || target_type == "float64") {
      std::memcpy(&v, raw, 8);
    } else {
      for (size_t k = 0; k < target_size; ++k) v += raw[k];  // integer: nonzero test only
    }
    out[i] = v != 0.0;
  }
  return out;
}

Result<std::pair<PointCloud, std::vector<uint8_t>>> LoadFlaggedSurface(const std::string& path) {
  io::ReadReport report;
  auto cloud = io::ReadCloud(path, &report);
  if (!cloud.ok()) return cloud.status();
  auto flags = ReadPlyVertexFlag(path, "observable");
  if (!flags.ok()) return flags.status();
  if (report.dropped_non_finite != 0 || flags->size() != cloud->size())
    return Status::InvalidArgument(path + ": " + std::to_string(flags->size()) + " observable flags for " +
                                   std::to_string(cloud->size()) + " points (non-finite points dropped?)");
  return std::make_pair(std::move(*cloud), std::move(*flags));
}

// ------------------------------------------------------------------------------ modes --

int RunQuality(const Opts& o, const Globals& g) {
  auto E = Load(o.map, "--map");
  if (!E.ok()) return PrintError(g, E.status());
  auto G = Load(o.gt, "--gt");
  if (!G.ok()) return PrintError(g, G.status());
  eval::MapQualityParams p;
  p.downsample_voxel_m = o.voxel_m;
  p.register_to_gt = !o.no_register;
  p.taus_m = Taus(o.tau_m);
  p.compute_mme = !o.no_mme;
  p.compute_awd = !o.no_awd;
  p.mme_max_points = o.mme_max_points;
  p.keep_distances = !o.render.empty();
  p.num_threads = o.threads;
  ProgressBar bar(g, "evaluate");
  bar.Update(0.1, "metrics");
  auto r = eval::EvaluateMapQuality(*E, *G, p);
  bar.Finish();
  if (!r.ok()) return PrintError(g, r.status());
  if (!o.render.empty()) {
    std::vector<render::Rgb> colors(r->map_to_gt_m.size());
    const render::Rgb kGhost = {150, 0, 150};
    for (size_t i = 0; i < colors.size(); ++i) {
      const float d = r->map_to_gt_m[i];
      colors[i] = d > o.tau_m ? kGhost : render::Ramp(d / o.tau_m);
    }
    render::BevOptions bo;
    bo.title = "E coloured by distance to G (tau " + Fmt(o.tau_m, 2) + " m)";
    bo.legend = {{"0 m", render::Ramp(0.f)},
                 {Fmt(o.tau_m / 2, 2) + " m", render::Ramp(0.5f)},
                 {Fmt(o.tau_m, 2) + " m", render::Ramp(1.f)},
                 {"> " + Fmt(o.tau_m, 2) + " m (ghost)", kGhost}};
    const Status s = render::WriteBevPng(o.render, r->map_points_evaluated, colors, bo);
    if (!s.ok()) return PrintError(g, s);
  }
  if (g.json) {
    nlohmann::json j;
    j["mode"] = "quality";
    j["map"] = o.map;
    j["gt"] = o.gt;
    j["map_points"] = r->map_points_input;
    j["gt_points"] = r->gt_points_input;
    j["map_points_downsampled"] = r->map_points;
    j["gt_points_downsampled"] = r->gt_points;
    j["downsample_voxel_m"] = o.voxel_m;
    j["registered"] = r->registered;
    if (r->registered) {
      j["registration"] = {{"converged", r->registration_converged},
                           {"fitness", r->registration_fitness},
                           {"map_points", r->registration_map_points},
                           {"gt_points", r->registration_gt_points},
                           {"T_gt_map", ToRowMajor16(r->T_gt_map)}};
    }
    j["correspondences"] = r->correspondences;
    j["CD"] = r->chamfer_m;
    j["mean_map_to_gt_m"] = r->mean_map_to_gt_m;
    j["mean_gt_to_map_m"] = r->mean_gt_to_map_m;
    if (p.compute_mme) j["MME"] = r->mme, j["mme_points"] = r->mme_points;
    if (p.compute_awd) j["AWD"] = r->awd.awd_m, j["SCS"] = r->awd.scs, j["awd_voxels"] = r->awd.voxels;
    nlohmann::json taus = nlohmann::json::array();
    for (const auto& t : r->per_tau)
      taus.push_back({{"tau_m", t.tau_m}, {"AC", t.ac_m}, {"COM", t.com}, {"coverage", t.coverage},
                      {"ghost_ratio", t.ghost_ratio}, {"RMSE", t.rmse_m}, {"inliers", t.inliers}});
    j["per_tau"] = taus;
    j["seconds"] = {{"prepare", r->seconds_prepare}, {"register", r->seconds_register},
                    {"distances", r->seconds_distances}, {"mme", r->seconds_mme},
                    {"awd", r->seconds_awd}};
    PrintJson(j);
    return 0;
  }
  std::cout << "E: " << o.map << " (" << r->map_points_input << " points, " << r->map_points
            << " after " << Fmt(o.voxel_m, 3) << " m downsampling)\n"
            << "G: " << o.gt << " (" << r->gt_points_input << " points, " << r->gt_points << ")\n";
  if (r->registered)
    std::cout << "registered E to G by GICP: " << (r->registration_converged ? "converged" : "NOT converged")
              << " on " << r->registration_map_points << " / " << r->registration_gt_points
              << " points, T_gt_map = " << ToString(r->T_gt_map) << "\n";
  else
    std::cout << "not registered (--no-register)\n";
  Table t({"tau (m)", "AC (m)", "COM", "coverage", "ghost_ratio", "RMSE (m)"});
  for (const auto& m : r->per_tau)
    t.Row({Fmt(m.tau_m, 2), Fmt(m.ac_m), Fmt(m.com), Fmt(m.coverage), Fmt(m.ghost_ratio), Fmt(m.rmse_m)});
  t.Print();
  Table u({"metric", "value"});
  u.Row({"CD (m)", Fmt(r->chamfer_m)});
  u.Row({"  mean nn(E->G) (m)", Fmt(r->mean_map_to_gt_m)});
  u.Row({"  mean nn(G->E) (m)", Fmt(r->mean_gt_to_map_m)});
  u.Row({"correspondences |C|", std::to_string(r->correspondences)});
  if (p.compute_mme) u.Row({"MME", Fmt(r->mme) + "  (" + std::to_string(r->mme_points) + " points)"});
  if (p.compute_awd) {
    u.Row({"AWD (m)", Fmt(r->awd.awd_m) + "  (" + std::to_string(r->awd.voxels) + " voxels)"});
    u.Row({"SCS", Fmt(r->awd.scs)});
  }
  u.Print();
  if (!o.render.empty()) std::cout << "render: " << o.render << "\n";
  return 0;
}

int RunStates(const Opts& o, const Globals& g) {
#ifndef MAPKEEP_HAVE_IO_SESSION
  (void)o;
  return PrintError(g, Status::Unsupported("evaluate --states: this build's io module has no session reader yet"));
#else
  auto session = io::OpenSession(o.states);
  if (!session.ok()) return PrintError(g, session.status());
  const fs::path gt_dir = fs::path(o.states) / "gt";
  auto T = ReadTransformFile((gt_dir / "T_map_session.txt").string());
  if (!T.ok()) return PrintError(g, T.status());
  auto out_map = Load(o.map, "--map");
  if (!out_map.ok()) return PrintError(g, out_map.status());
  std::vector<Eigen::Vector3f> pts;
  std::vector<uint8_t> states;
  ProgressBar bar(g, "states");
  for (size_t i = 0; i < session->num_scans(); ++i) {
    bar.Update(double(i) / session->num_scans(), "scan " + std::to_string(i));
    io::ReadReport rep;
    auto scan = io::LoadScan(*session, i, &rep);
    if (!scan.ok()) return PrintError(g, scan.status());
    const std::string stem = fs::path(session->scan_files[i]).stem().string();
    const std::string sp = (gt_dir / "states" / (stem + ".bin")).string();
    auto bytes = io::ReadFileBytes(sp);
    if (!bytes.ok()) return PrintError(g, bytes.status());
    if (rep.dropped_non_finite != 0 || bytes->size() != scan->size())
      return PrintError(g, Status::InvalidArgument(sp + ": " + std::to_string(bytes->size()) +
                                                   " states for " + std::to_string(scan->size()) +
                                                   " points of " + session->scan_files[i]));
    const Eigen::Isometry3f T_map_scan = (*T * session->T_session_scan[i]).cast<float>();
    for (const auto& p : scan->points) pts.push_back(T_map_scan * p);
    states.insert(states.end(), bytes->begin(), bytes->end());
  }
  bar.Finish();
  eval::StatesParams sp;
  sp.r_keep_m = o.r_keep_m;
  sp.num_threads = o.threads;
  auto r = eval::EvaluateStates(pts, states, out_map->points, sp);
  if (!r.ok()) return PrintError(g, r.status());
  if (g.json) {
    PrintJson({{"mode", "states"}, {"session", o.states}, {"map", o.map}, {"r_keep_m", o.r_keep_m},
               {"input_points", pts.size()}, {"static", r->static_total}, {"static_kept", r->static_kept},
               {"quasi_static", r->quasi_total}, {"quasi_static_removed", r->quasi_removed},
               {"dynamic", r->dynamic_total}, {"dynamic_removed", r->dynamic_removed},
               {"ignored", r->ignored}, {"SA", r->sa}, {"QA", r->qa}, {"DA", r->da},
               {"DA_all", r->da_all}, {"AA", r->aa}, {"HA", r->ha}});
    return 0;
  }
  std::cout << "input: " << o.states << " (" << session->num_scans() << " scans, " << pts.size()
            << " points), output map: " << o.map << " (" << out_map->size() << " points), r_keep "
            << Fmt(o.r_keep_m, 3) << " m\n";
  Table t({"state", "points", "kept", "removed"});
  t.Row({"static", std::to_string(r->static_total), std::to_string(r->static_kept),
         std::to_string(r->static_total - r->static_kept)});
  t.Row({"quasi-static", std::to_string(r->quasi_total), std::to_string(r->quasi_total - r->quasi_removed),
         std::to_string(r->quasi_removed)});
  t.Row({"dynamic", std::to_string(r->dynamic_total), std::to_string(r->dynamic_total - r->dynamic_removed),
         std::to_string(r->dynamic_removed)});
  t.Print();
  Table m({"SA", "QA", "DA", "DA_all", "AA", "HA"});
  m.Row({Fmt(r->sa), Fmt(r->qa), Fmt(r->da), Fmt(r->da_all), Fmt(r->aa), Fmt(r->ha)});
  m.Print();
  return 0;
#endif
}

int RunChanges(const Opts& o, const Globals& g) {
  const fs::path gt_dir = fs::path(o.changes) / "gt";
  auto map = Load(o.map, "--map");
  if (!map.ok()) return PrintError(g, map.status());
  auto removed = Load((gt_dir / "removed_surface.ply").string(), "removed surface");
  if (!removed.ok()) return PrintError(g, removed.status());
  auto added = Load((gt_dir / "added_surface.ply").string(), "added surface");
  if (!added.ok()) return PrintError(g, added.status());
  auto stat = LoadFlaggedSurface((gt_dir / "static_map.ply").string());
  if (!stat.ok()) return PrintError(g, stat.status());
  eval::ChangeTruth truth;
  truth.removed_surface = std::move(removed->points);
  truth.added_surface = std::move(added->points);
  truth.static_surface = std::move(stat->first.points);
  truth.observed_by_session = std::move(stat->second);
  eval::ChangeParams cp;
  cp.tau_m = o.tau_m;
  cp.truth_radius_m = o.tau_m;
  cp.num_threads = o.threads;
  std::string unobserved_source = "static samples not observable by the session";
  if (!o.prior_gt.empty()) {
    auto prev = LoadFlaggedSurface((fs::path(o.prior_gt) / "gt" / "static_map.ply").string());
    if (!prev.ok()) return PrintError(g, prev.status());
    // A sample counts as observed by the prior when the previous epoch's nearest sample (within
    // tau) was observable; surfaces that did not exist then were not observed.
    const KdTree3f tree(prev->first.points);
    truth.observed_by_prior.assign(truth.static_surface.size(), 0);
    for (size_t i = 0; i < truth.static_surface.size(); ++i) {
      uint32_t j;
      float d2;
      if (tree.Nearest(truth.static_surface[i], &j, &d2) && d2 <= cp.tau_m * cp.tau_m)
        truth.observed_by_prior[i] = prev->second[j];
    }
    unobserved_source = "static samples observed by the prior's sessions, not by this session";
  }
  if (!o.prior.empty()) {
    auto prior = Load(o.prior, "--prior");
    if (!prior.ok()) return PrintError(g, prior.status());
    const KdTree3f tree(truth.static_surface);
    for (const auto& p : prior->points) {
      uint32_t j;
      float d2;
      if (tree.Nearest(p, &j, &d2) && d2 <= cp.tau_m * cp.tau_m && !truth.observed_by_session[j])
        truth.prior_unobserved.push_back(p);
    }
    unobserved_source = "prior map points on static surface the session could not observe";
  } else {
    for (size_t i = 0; i < truth.static_surface.size(); ++i)
      if (!truth.observed_by_session[i] &&
          (truth.observed_by_prior.empty() || truth.observed_by_prior[i]))
        truth.prior_unobserved.push_back(truth.static_surface[i]);
  }
  auto r = eval::EvaluateChanges(*map, truth, cp);
  if (!r.ok()) return PrintError(g, r.status());
  std::optional<eval::DeltaResult> delta;
  if (!o.delta.empty()) {
    auto dm = Load(o.delta, "--delta");
    if (!dm.ok()) return PrintError(g, dm.status());
    // Recall counts the added surface the session could observe.
    eval::ChangeTruth dt;
    dt.removed_surface = truth.removed_surface;
    const KdTree3f ts(truth.static_surface);
    for (const auto& p : truth.added_surface) {
      uint32_t j;
      float d2;
      if (ts.Nearest(p, &j, &d2) && d2 <= cp.tau_m * cp.tau_m && truth.observed_by_session[j])
        dt.added_surface.push_back(p);
    }
    auto dr = eval::EvaluateDeltaMap(*dm, dt, truth, cp);
    if (!dr.ok()) return PrintError(g, dr.status().WithContext(o.delta));
    delta = *dr;
  }
  if (g.json) {
    nlohmann::json j = {{"mode", "changes"}, {"epoch", o.changes}, {"map", o.map}, {"tau_m", o.tau_m},
                        {"removed_residue", r->removed_residue}, {"added_coverage", r->added_coverage},
                        {"unobserved_kept", r->unobserved_kept}, {"removed_samples", r->removed_samples},
                        {"added_samples", r->added_samples}, {"unobserved_samples", r->unobserved_samples},
                        {"unobserved_source", unobserved_source}};
    if (r->has_confusion) {
      nlohmann::json conf = nlohmann::json::object();
      for (int t = 1; t < kNumChangeClasses; ++t) {
        nlohmann::json row = nlohmann::json::object();
        for (int p = 0; p < kNumChangeClasses; ++p)
          row[ChangeClassName(static_cast<ChangeClass>(p))] = r->confusion[t][p];
        conf[ChangeClassName(static_cast<ChangeClass>(t))] = row;
      }
      j["confusion"] = conf;  // truth -> predicted -> count
      j["accuracy"] = r->accuracy;
      j["points_without_truth"] = r->points_without_truth;
    }
    if (delta)
      j["delta"] = {{"map", o.delta},
                    {"points", delta->delta_points},
                    {"precision", delta->precision},
                    {"recall_added", delta->recall_added},
                    {"recall_removed", delta->recall_removed},
                    {"added_samples_observable", delta->added_samples},
                    {"removed_samples", delta->removed_samples},
                    {"emerging_points", delta->emerging_points},
                    {"emerging_true", delta->emerging_true},
                    {"obsolete_points", delta->obsolete_points},
                    {"obsolete_true", delta->obsolete_true}};
    PrintJson(j);
    return 0;
  }
  Table t({"metric", "value", "samples"});
  t.Row({"removed_residue", Fmt(r->removed_residue), std::to_string(r->removed_samples)});
  t.Row({"added_coverage", Fmt(r->added_coverage), std::to_string(r->added_samples)});
  t.Row({"unobserved_kept", Fmt(r->unobserved_kept), std::to_string(r->unobserved_samples)});
  if (delta) {
    t.Row({"delta_precision", Fmt(delta->precision), std::to_string(delta->delta_points) + " delta points"});
    t.Row({"delta_recall (added)", Fmt(delta->recall_added),
           std::to_string(delta->added_samples) + " observable added"});
    t.Row({"delta_recall (removed)", Fmt(delta->recall_removed), std::to_string(delta->removed_samples)});
  }
  t.Print();
  std::cout << "unobserved region: " << unobserved_source << "\n";
  if (r->has_confusion) {
    std::vector<std::string> head = {"truth \\ predicted"};
    for (int p = 0; p < kNumChangeClasses; ++p) head.push_back(ChangeClassName(static_cast<ChangeClass>(p)));
    head.push_back("recall");
    Table c(head);
    for (int tr = 1; tr < kNumChangeClasses; ++tr) {
      std::vector<std::string> row = {ChangeClassName(static_cast<ChangeClass>(tr))};
      for (int p = 0; p < kNumChangeClasses; ++p) row.push_back(std::to_string(r->confusion[tr][p]));
      row.push_back(Fmt(r->recall[tr], 3));
      c.Row(row);
    }
    c.Print();
    std::cout << "accuracy " << Fmt(r->accuracy) << " over points with known truth; "
              << r->points_without_truth << " points without truth\n";
  } else {
    std::cout << "(the map has no change field: no confusion matrix)\n";
  }
  return 0;
}

int RunAlign(const Opts& o, const Globals& g) {
  if (o.gt_transform.empty())
    return PrintError(g, Status::InvalidArgument("--align needs --gt-transform FILE"));
  auto est = ReadTransformFile(o.align);
  if (!est.ok()) return PrintError(g, est.status());
  auto gt = ReadTransformFile(o.gt_transform);
  if (!gt.ok()) return PrintError(g, gt.status());
  const eval::AlignResult r = eval::EvaluateAlignment(*est, *gt);
  if (g.json) {
    PrintJson({{"mode", "align"}, {"translation_error_m", r.translation_error_m},
               {"rotation_error_deg", r.rotation_error_deg}, {"success", r.success},
               {"tight_success", r.tight_success}});
    return 0;
  }
  Table t({"translation error (m)", "rotation error (deg)", "success (0.2 m, 1 deg)",
           "tight (0.05 m, 0.2 deg)"});
  t.Row({Fmt(r.translation_error_m), Fmt(r.rotation_error_deg), r.success ? "yes" : "no",
         r.tight_success ? "yes" : "no"});
  t.Print();
  return 0;
}

int RunEvaluate(const Opts& o, const Globals& g) {
  const int modes = !o.gt.empty() + !o.states.empty() + !o.changes.empty() + !o.align.empty();
  if (modes != 1)
    return PrintError(g, Status::InvalidArgument(
                             "evaluate: give exactly one of --gt, --states, --changes, --align"));
  if (!(o.tau_m > 0.0f)) return PrintError(g, Status::InvalidArgument("--tau must be > 0"));
  if (!o.align.empty()) return RunAlign(o, g);
  if (o.map.empty()) return PrintError(g, Status::InvalidArgument("evaluate: --map is required"));
  if (!o.gt.empty()) return RunQuality(o, g);
  if (!o.states.empty()) return RunStates(o, g);
  return RunChanges(o, g);
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("evaluate", "map quality, removal, change and alignment metrics");
  auto o = std::make_shared<Opts>();
  cmd->add_option("--map", o->map, "the estimated / output / lifelong map (PCD, PLY, BIN, LAS, or store:NAME[@VERSION])");
  cmd->add_option("--gt", o->gt, "ground-truth map: map-quality mode");
  cmd->add_option("--states", o->states, "simulated session directory with gt/states: states mode");
  cmd->add_option("--changes", o->changes, "simulated epoch directory with gt/: changes mode");
  cmd->add_option("--align", o->align, "report JSON (T_map_session) or matrix file: align mode");
  cmd->add_option("--gt-transform", o->gt_transform, "true T_map_session (matrix file or JSON)");
  cmd->add_option("--tau", o->tau_m, "threshold tau in metres (also reports 0.1 and 0.05)")
      ->capture_default_str();
  cmd->add_option("--voxel", o->voxel_m, "downsampling voxel (m) for map quality, 0 = none")
      ->capture_default_str();
  cmd->add_flag("--no-register", o->no_register, "do not register E to G (shared frames)");
  cmd->add_flag("--no-mme", o->no_mme, "skip MME (the slowest metric)");
  cmd->add_flag("--no-awd", o->no_awd, "skip AWD and SCS");
  cmd->add_option("--mme-max-points", o->mme_max_points, "MME on at most N points of E (0 = all)");
  cmd->add_option("--r-keep", o->r_keep_m, "states mode: kept-point radius (m)")->capture_default_str();
  cmd->add_option("--prior", o->prior, "changes mode: the prior map (for unobserved_kept; a file or store:NAME[@VERSION])");
  cmd->add_option("--prior-gt", o->prior_gt, "changes mode: the prior epoch directory (its gt/)");
  cmd->add_option("--delta", o->delta, "changes mode: the delta map (precision / recall)");
  cmd->add_option("--render", o->render, "map quality: BEV PNG of E coloured by distance to G");
  cmd->add_option("--threads", o->threads, "worker threads (0 = all cores)");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->footer(kHelpFooter);
  cmd->callback([o, &g] {
    auto r = *o;
    std::vector<MapSource> keep;  // store:NAME[@VERSION] exports live until the command ends
    ResolveOrExit(g, &r.map, "--map", &keep);
    ResolveOrExit(g, &r.prior, "--prior", &keep);
    Exit(RunEvaluate(r, g));
  });
}

const Registration kReg("evaluate", Setup);

}  // namespace
}  // namespace mapkeep::cli
