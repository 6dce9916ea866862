// mapkeep align --map MAP --session SESSION [--guess "16 numbers" | --guess-file F] [--json]
//                [--render OUT.png]
// Estimates T_map_session (the map is never moved) and prints it with its quality; exit code 3
// when the quality gate rejects the session.

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>

#include "client/cli.h"
#include "client/map_source.h"
#include "core/align/aligner.h"
#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "core/render/bev_render.h"

namespace mapkeep::cli {
namespace {

struct AlignOpts {
  std::string map, session, guess, guess_file, render;
  double min_overlap = -1, min_inlier_ratio = -1, max_rmse_m = -1;
  float session_voxel_m = 0.1f;
};

Result<Isometry3d> ParseGuess(const std::string& text, const std::string& what) {
  std::istringstream in(text);
  std::vector<double> v;
  double x;
  while (in >> x) v.push_back(x);
  if (!in.eof()) return Status::InvalidArgument(what + ": not a list of numbers");
  if (v.size() == 16) return FromRowMajor16(v.data(), what);
  if (v.size() == 12) return FromRowMajor12(v.data(), what);
  return Status::InvalidArgument(what + ": expected 16 (4x4) or 12 (3x4) numbers, got " +
                                 std::to_string(v.size()));
}

std::string Fmt(double v, const char* f = "%.3f") {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

int RunAlign(const AlignOpts& o, const Globals& g) {
  // A session directory as the map: its accumulated points, in its own frame (the map frame).
  std::error_code ec;
  auto map = std::filesystem::is_directory(o.map, ec) ? [&]() -> Result<PointCloud> {
    auto dir = io::OpenSession(o.map);
    if (!dir.ok()) return dir.status();
    return io::AccumulateSession(*dir, io::AccumulateOptions{});
  }() : io::ReadCloud(o.map);
  if (!map.ok()) return PrintError(g, map.status());
  auto session = io::OpenSession(o.session);
  if (!session.ok()) return PrintError(g, session.status());
  io::AccumulateOptions acc;
  acc.voxel_size_m = o.session_voxel_m;
  ProgressBar bar(g, "align");
  bar.Update(0.05, "loading session");
  auto session_map = io::AccumulateSession(*session, acc);
  if (!session_map.ok()) return PrintError(g, session_map.status());
  std::optional<Isometry3d> guess = session->meta.initial_guess;
  std::string guess_source = guess ? "session.json" : "none";
  if (!o.guess.empty() || !o.guess_file.empty()) {
    std::string text = o.guess;
    if (!o.guess_file.empty()) {
      std::ifstream f(o.guess_file);
      if (!f) return PrintError(g, Status::NotFound(o.guess_file + ": cannot open"));
      std::stringstream ss;
      ss << f.rdbuf();
      text = ss.str();
    }
    auto T = ParseGuess(text, o.guess_file.empty() ? "--guess" : o.guess_file);
    if (!T.ok()) return PrintError(g, T.status());
    guess = *T;
    guess_source = o.guess_file.empty() ? "--guess" : o.guess_file;
  }
  align::AlignParams params;
  if (o.min_overlap >= 0) params.gate.min_overlap = o.min_overlap;
  if (o.min_inlier_ratio >= 0) params.gate.min_inlier_ratio = o.min_inlier_ratio;
  if (o.max_rmse_m >= 0) params.gate.max_rmse_m = o.max_rmse_m;
  bar.Update(0.2, "aligning");
  auto r = align::AlignSession(*map, *session_map, params, guess);
  bar.Finish();
  if (!r.ok()) return PrintError(g, r.status());

  if (!o.render.empty()) {
    PointCloud moved = Transformed(*session_map, r->T_map_session);
    std::vector<render::BevLayer> layers = {{&map->points, {150, 150, 150}},
                                            {&moved.points, {230, 60, 30}}};
    render::BevOptions bo;
    bo.title = std::string("align: ") + (r->accepted ? "accepted" : "REJECTED") + " (" + r->path + ")";
    bo.legend = {{"map", {150, 150, 150}}, {"session (aligned)", {230, 60, 30}}};
    const Status st = render::WriteBevOverlayPng(o.render, layers, bo);
    if (!st.ok()) return PrintError(g, st);
  }

  const auto m = ToRowMajor16(r->T_map_session);
  if (g.json) {
    nlohmann::json j;
    j["T_map_session"] = std::vector<double>(m.begin(), m.end());
    j["accepted"] = r->accepted;
    j["rejection_reason"] = r->rejection_reason;
    j["path"] = r->path;
    j["guess"] = guess_source;
    j["quality"] = {{"fitness", r->fitness},
                    {"inlier_ratio", r->inlier_ratio},
                    {"structure_inlier_ratio", r->structure_inlier_ratio},
                    {"rmse_m", r->rmse_m},
                    {"overlap", r->overlap},
                    {"overlap_area_m2", r->overlap_area_m2},
                    {"structure_inlier_area_m2", r->structure_inlier_area_m2},
                    {"session_inlier_ratio", r->session_inlier_ratio},
                    {"session_structure_inlier_ratio", r->session_structure_inlier_ratio},
                    {"iterations", r->iterations},
                    {"converged", r->converged}};
    j["coarse"] = {{"matches", r->coarse_matches},
                   {"inliers", r->coarse_inliers},
                   {"hypotheses_tried", r->hypotheses_tried},
                   {"coarse_fine_translation_m", r->coarse_fine_translation_m},
                   {"coarse_fine_rotation_deg", r->coarse_fine_rotation_deg}};
    j["time_s"] = {{"coarse", r->coarse_time_s}, {"fine", r->fine_time_s}};
    j["points"] = {{"map", map->size()}, {"session", session_map->size()}};
    if (!o.render.empty()) j["render"] = o.render;
    PrintJson(j);
  } else {
    std::printf("%s (path: %s, guess: %s)\n",
                r->accepted ? "accepted" : ("REJECTED: " + r->rejection_reason).c_str(),
                r->path.c_str(), guess_source.c_str());
    std::printf("T_map_session:\n");
    for (int i = 0; i < 4; ++i)
      std::printf("  %12.6f %12.6f %12.6f %12.6f\n", m[4 * i], m[4 * i + 1], m[4 * i + 2], m[4 * i + 3]);
    Table t({"quality", "value"});
    t.Row({"overlap", Fmt(100 * r->overlap, "%.1f%%") + " (" + Fmt(r->overlap_area_m2, "%.0f") + " m^2)"});
    t.Row({"inlier ratio (overlap / session)", Fmt(100 * r->inlier_ratio, "%.1f%%") + " / " +
                                                   Fmt(100 * r->session_inlier_ratio, "%.1f%%")});
    t.Row({"structure inlier ratio (overlap / session)",
           Fmt(100 * r->structure_inlier_ratio, "%.1f%%") + " / " +
               Fmt(100 * r->session_structure_inlier_ratio, "%.1f%%")});
    t.Row({"matched structure", Fmt(r->structure_inlier_area_m2, "%.1f") + " m^2"});
    t.Row({"RMSE", Fmt(r->rmse_m) + " m"});
    t.Row({"fitness", Fmt(r->fitness, "%.4f")});
    t.Row({"iterations", std::to_string(r->iterations) + (r->converged ? " (converged)" : "")});
    t.Row({"coarse matches / inliers", std::to_string(r->coarse_matches) + " / " +
                                           std::to_string(r->coarse_inliers)});
    t.Row({"coarse vs fine", Fmt(r->coarse_fine_translation_m) + " m, " +
                                 Fmt(r->coarse_fine_rotation_deg, "%.2f") + " deg"});
    t.Row({"time coarse / fine", Fmt(r->coarse_time_s, "%.2f") + " s / " + Fmt(r->fine_time_s, "%.2f") + " s"});
    t.Print();
    if (!o.render.empty()) std::printf("render: %s\n", o.render.c_str());
  }
  return r->accepted ? 0 : 3;
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand(
      "align", "place a session in a map's frame (LLMF BEV ORB + RANSAC, then GICP, quality gate)");
  auto o = std::make_shared<AlignOpts>();
  cmd->add_option("--map", o->map, "map file (PCD/PLY/LAS/KITTI .bin), session directory or store:NAME[@VERSION]; map frame")->required();
  cmd->add_option("--session", o->session, "session directory, session map file or store:NAME[@VERSION]")->required();
  auto* gs = cmd->add_option("--guess", o->guess, "T_map_session guess: 16 numbers (4x4 row-major) or 12 (3x4)");
  cmd->add_option("--guess-file", o->guess_file, "file holding the guess (16 or 12 numbers)")->excludes(gs);
  cmd->add_option("--render", o->render, "write a BEV PNG of both clouds after alignment");
  cmd->add_option("--min-overlap", o->min_overlap, "quality gate: minimum overlap (0..1)");
  cmd->add_option("--min-inlier-ratio", o->min_inlier_ratio, "quality gate: minimum inlier ratio (0..1)");
  cmd->add_option("--max-rmse", o->max_rmse_m, "quality gate: maximum RMSE (m)");
  cmd->add_option("--session-voxel", o->session_voxel_m, "voxel filter of the accumulated session (m)");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] {
    AlignOpts r = *o;
    std::vector<MapSource> keep;  // store:NAME[@VERSION] exports live until the command ends
    ResolveOrExit(g, &r.map, "--map", &keep);
    ResolveOrExit(g, &r.session, "--session", &keep);
    Exit(RunAlign(r, g));
  });
}

const Registration kReg("align", Setup);

}  // namespace
}  // namespace mapkeep::cli
