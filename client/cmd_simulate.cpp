// mapkeep simulate --preset block|campus|district|town --seed N --epochs K --out DIR [--scans N]
//   [--beams B | --sensor MODEL] [--label-noise p] [--object-confusion p] [--json]: a simulated site, one session directory with ground
// truth (gt/) per epoch, and a summary.

#include "client/cmd_simulate.h"

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <map>
#include <memory>

#include "core/common/semantic.h"

namespace mapkeep::cli {

namespace {

double Since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

std::string Fmt(double v, int prec = 2) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", prec, v);
  return b;
}

}  // namespace

Result<SimulateSummary> SimulateSite(const SimulateOptions& o, const Globals& g) {
  const auto t_start = std::chrono::steady_clock::now();
  MAPKEEP_ASSIGN_OR_RETURN(const sim::SitePreset preset, sim::ParseSitePreset(o.preset));
  if (o.out.empty()) return Status::InvalidArgument("--out DIR is required");
  if (o.epochs < 1 || o.epochs > 100) return Status::InvalidArgument("--epochs must be in [1, 100]");
  sim::LidarParams lp;
  if (!o.sensor.empty()) {
    auto preset_lidar = sim::LidarPreset(o.sensor);
    if (!preset_lidar.ok()) return preset_lidar.status().WithContext("--sensor");
    lp = *preset_lidar;
  } else {
    lp.beams = o.beams;
  }
  lp.azimuth_resolution_deg = o.azimuth_resolution_deg;
  sim::WorldParams wp;
  wp.preset = preset;
  wp.seed = o.seed;
  wp.num_epochs = o.epochs;
  MAPKEEP_ASSIGN_OR_RETURN(const sim::World world, sim::GenerateWorld(wp));
  SimulateSummary sum;
  sum.preset = o.preset;
  sum.seed = o.seed;
  sum.epochs = o.epochs;
  sum.out = o.out;
  sum.objects = world.objects.size();
  sum.extent_m[0] = world.extent_m.min().x();
  sum.extent_m[1] = world.extent_m.min().y();
  sum.extent_m[2] = world.extent_m.max().x();
  sum.extent_m[3] = world.extent_m.max().y();
  sum.generate_s = Since(t_start);

  // Objects per kind/class and state, per epoch.
  std::map<std::string, std::vector<std::array<int, 3>>> counts;
  for (const auto& ob : world.objects) {
    const std::string key = std::string(sim::ObjectKindName(ob.kind)) + " (" +
                            semantic::ClassName(ob.semantic_class) + ")";
    auto& v = counts[key];
    v.resize(o.epochs, {0, 0, 0});
    for (int e = 0; e < o.epochs; ++e)
      if (ob.ExistsIn(e)) ++v[e][static_cast<int>(ob.state[e])];
  }
  sum.objects_json = nlohmann::json::array();
  for (const auto& [key, v] : counts) {
    nlohmann::json per = nlohmann::json::array();
    for (const auto& c : v) per.push_back({{"static", c[0]}, {"quasi_static", c[1]}, {"dynamic", c[2]}});
    sum.objects_json.push_back({{"kind", key}, {"per_epoch", per}});
  }

  std::error_code ec;
  std::filesystem::create_directories(o.out, ec);
  if (ec) return Status::IoError(o.out + ": cannot create: " + ec.message());
  ProgressBar bar(g, "simulate");
  for (int e = 0; e < o.epochs; ++e) {
    EpochSummary es;
    es.epoch = e;
    char name[32];
    std::snprintf(name, sizeof name, "epoch_%02d", e);
    es.dir = (std::filesystem::path(o.out) / name).string();
    bar.Update(static_cast<double>(e) / o.epochs, std::string(name) + ": scans");
    sim::SessionParams sp;
    sp.epoch = e;
    sp.seed = o.seed * 1000003ull + static_cast<uint64_t>(e);
    sp.num_scans = o.scans;
    sp.scan_spacing_m = o.scan_spacing_m;
    sp.label_noise = o.label_noise;
    sp.object_confusion = o.object_confusion;
    sp.robot = "sim-robot-" + std::to_string(e % 2);
    if (o.no_guess && e > 0) {
      sp.write_initial_guess = false;
      sp.session_yaw_max_deg = 180.0;
      sp.session_shift_max_m = 20.0;
    }
    auto t0 = std::chrono::steady_clock::now();
    MAPKEEP_ASSIGN_OR_RETURN(const sim::SimSession s, sim::SimulateSession(world, sp, lp));
    es.simulate_s = Since(t0);
    es.scans = s.scans.size();
    es.points = s.num_points();
    for (const auto& st : s.states)
      for (uint8_t v : st) ++es.points_by_state[v < 3 ? v : 0];
    for (const auto& c : world.changes)
      if (c.epoch == e) {
        const sim::Object* ob = world.FindObject(c.object_id);
        es.changes.push_back(c.what + " (" + (ob ? sim::ObjectKindName(ob->kind) : "?") + " " +
                             std::to_string(c.object_id) + ")");
      }
    bar.Update((e + 0.5) / o.epochs, std::string(name) + ": writing");
    t0 = std::chrono::steady_clock::now();
    sim::WriteParams wrp;
    wrp.surface.spacing_m = o.surface_spacing_m > 0.0 ? o.surface_spacing_m
                            : preset == sim::SitePreset::kBlock  ? 0.1
                            : preset == sim::SitePreset::kCampus ? 0.2
                            : preset == sim::SitePreset::kTown   ? 0.2
                                                                 : 0.5;
    MAPKEEP_RETURN_IF_ERROR(sim::WriteSimulatedSession(es.dir, world, s, wrp).WithContext(es.dir));
    es.write_s = Since(t0);
    sum.per_epoch.push_back(std::move(es));
  }
  bar.Finish();
  sum.total_s = Since(t_start);
  return sum;
}

nlohmann::json SimulateSummaryJson(const SimulateSummary& s) {
  nlohmann::json epochs = nlohmann::json::array();
  for (const auto& e : s.per_epoch)
    epochs.push_back({{"epoch", e.epoch},
                      {"dir", e.dir},
                      {"scans", e.scans},
                      {"points", e.points},
                      {"points_static", e.points_by_state[0]},
                      {"points_quasi_static", e.points_by_state[1]},
                      {"points_dynamic", e.points_by_state[2]},
                      {"changes", e.changes},
                      {"simulate_s", e.simulate_s},
                      {"write_s", e.write_s}});
  return {{"preset", s.preset},
          {"seed", s.seed},
          {"epochs", s.epochs},
          {"out", s.out},
          {"objects", s.objects},
          {"extent_m", {s.extent_m[0], s.extent_m[1], s.extent_m[2], s.extent_m[3]}},
          {"objects_by_kind", s.objects_json},
          {"sessions", epochs},
          {"generate_s", s.generate_s},
          {"total_s", s.total_s}};
}

void PrintSimulateSummary(const SimulateSummary& s, const Globals& g) {
  if (g.json) {
    PrintJson(SimulateSummaryJson(s));
    return;
  }
  std::cout << "site: " << s.preset << ", seed " << s.seed << ", " << s.epochs << " epochs, "
            << s.objects << " objects, extent [" << Fmt(s.extent_m[0], 0) << ", "
            << Fmt(s.extent_m[1], 0) << "] .. [" << Fmt(s.extent_m[2], 0) << ", "
            << Fmt(s.extent_m[3], 0) << "] m\n\n";
  std::vector<std::string> header = {"objects (kind/class)"};
  for (int e = 0; e < s.epochs; ++e) header.push_back("epoch " + std::to_string(e) + " S/Q/D");
  Table objects(header);
  for (const auto& row : s.objects_json) {
    std::vector<std::string> cells = {row["kind"].get<std::string>()};
    for (const auto& c : row["per_epoch"])
      cells.push_back(std::to_string(c["static"].get<int>()) + "/" +
                      std::to_string(c["quasi_static"].get<int>()) + "/" +
                      std::to_string(c["dynamic"].get<int>()));
    objects.Row(cells);
  }
  objects.Print();
  std::cout << "\n";
  Table sessions({"session", "scans", "points", "static", "quasi-static", "dynamic", "sim s", "write s"});
  for (const auto& e : s.per_epoch)
    sessions.Row({e.dir, std::to_string(e.scans), HumanCount(static_cast<double>(e.points)),
                  HumanCount(static_cast<double>(e.points_by_state[0])),
                  HumanCount(static_cast<double>(e.points_by_state[1])),
                  HumanCount(static_cast<double>(e.points_by_state[2])), Fmt(e.simulate_s),
                  Fmt(e.write_s)});
  sessions.Print();
  std::cout << "\nchanges:\n";
  for (const auto& e : s.per_epoch) {
    if (e.epoch == 0) continue;
    std::cout << "  epoch " << e.epoch << ": ";
    if (e.changes.empty()) std::cout << "none";
    for (size_t i = 0; i < e.changes.size(); ++i) std::cout << (i ? ", " : "") << e.changes[i];
    std::cout << "\n";
  }
  std::cout << "\ntime: " << Fmt(s.total_s) << " s (world " << Fmt(s.generate_s, 3) << " s)\n";
}

namespace {

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand(
      "simulate", "simulate a site over epochs: session directories with ground truth (gt/)");
  auto o = std::make_shared<SimulateOptions>();
  cmd->add_option("--preset", o->preset, "block (~120 m), campus (~480 m), district (~1.9 km) or town (~300 m, the "
                  "independent family of issue 21)")
      ->capture_default_str();
  cmd->add_option("--seed", o->seed, "world seed (sessions derive theirs)")->capture_default_str();
  cmd->add_option("--epochs", o->epochs, "epochs (sessions), months apart")->capture_default_str();
  cmd->add_option("--out", o->out, "output directory (gets epoch_00, epoch_01, ...)")->required();
  cmd->add_option("--scans", o->scans, "scans per session")->capture_default_str();
  cmd->add_option("--beams", o->beams, "LiDAR beams: 16, 32, 64 or 128")->capture_default_str();
  cmd->add_option("--sensor", o->sensor,
                  "sensor model instead of --beams: uniform16|32|64|128, vlp16, vlp32c, hdl64e, os128 "
                  "(non-uniform beam tables)");
  cmd->add_option("--label-noise", o->label_noise, "share of points with a random wrong class")
      ->capture_default_str();
  cmd->add_option("--object-confusion", o->object_confusion,
                  "share of objects whose points all get a wrong class")
      ->capture_default_str();
  cmd->add_option("--azimuth-res", o->azimuth_resolution_deg, "azimuth resolution (deg)")
      ->capture_default_str();
  cmd->add_option("--scan-spacing", o->scan_spacing_m, "metres between scans")->capture_default_str();
  cmd->add_option("--surface-spacing", o->surface_spacing_m,
                  "sample spacing of gt/static_map.ply (m; 0 = 0.1 block, 0.2 campus/town, 0.5 district)")
      ->capture_default_str();
  cmd->add_flag("--no-guess", o->no_guess,
                "epochs after the first: no initial_guess, session frame turned by any yaw and shifted up to 20 m (for `locate`)");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] {
    auto sum = SimulateSite(*o, g);
    if (!sum.ok()) Exit(PrintError(g, sum.status()));
    PrintSimulateSummary(*sum, g);
    Exit(0);
  });
}

const Registration kReg("simulate", Setup);

}  // namespace
}  // namespace mapkeep::cli
