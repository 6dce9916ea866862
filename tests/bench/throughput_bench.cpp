// throughput_bench (issue 22): how fast mapkeep keeps up with a robot. One upload end to end
// (pipeline::RunProcess + writing its four maps, as `mapkeep process` does) on simulated
// sessions of 32/64/128-beam sensors and 60/600/6000 scans, with and without an initial guess,
// then a map-size sweep (the same session against a prior 1x/4x/16x/64x as large), with the
// ray-carving and set-difference baselines (tests/bench/baselines.h) on the same input.
//
//   throughput_bench [--quick] [--smoke] [--beams 32,64,128] [--scans 60,600,6000]
//                    [--guess both|yes|no] [--sweep 1,4,16,64] [--sweep-beams B]
//                    [--sweep-scans N] [--no-baselines] [--no-sweep] [--preset block]
//                    [--prior-scans N] [--tmp DIR] [--on-disk] [--keep-sessions]
//
// Real-time factor (RTF) = recording duration (scans / 10 Hz) / processing wall time; > 1 keeps
// up with the robot. Per stage: recording duration / that stage's wall time. The stage times
// are RunProcess's own (ProcessReport::timings: whatever stages it reports today, e.g. "prior
// session", "align", "session map", "persistence", "change+update") plus "write" (the four PCDs
// `mapkeep process` writes). CPU = user + system time of the process during the run; CPU / wall
// shows how many of the cores were used (2.0 = both of a 2-core machine). Peak RSS is the
// process's high-water mark during that run (reset before each run through
// /proc/self/clear_refs; when the kernel refuses, it is the peak so far and says so).
//
// Input: core/sim's block world (seed 1). The prior is epoch 0's session of --prior-scans scans
// of the same sensor in the map frame (true poses, voxel-filtered at 0.05 m), given as a map (as
// a store version is); the session is epoch 1 from the same route start (its first --prior-scans
// scans revisit the prior's path, the rest explore the route beyond it), odometry drift off,
// a 1 m / 3 deg noisy initial guess or none. The sweep tiles that prior k times side by side (copies 1 km apart) so the map
// grows while the session and its overlap stay the same. Simulation time is not counted.
//
// Sessions of more than ProcessParams::stream_chunk_points points are streamed (issue 22):
// read through pipeline::StreamOf and processed in chunks. --on-disk writes each session to a
// session directory under --tmp first (the simulation's copies freed) and RunProcess reads it
// from there scan by scan (pipeline::LoadSessionForProcess, counted as the stage "read"), as
// `mapkeep process` does: the peak RSS is then the pipeline's own, not the bench's copies of
// the session (140 M points for 6000 32-beam scans). No baselines in that mode (they need the
// session in memory). --keep-sessions leaves the directories (and prior.pcd) under --tmp.

#include <malloc.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <new>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "core/common/allocator.h"
#include "core/common/transform.h"
#include "core/common/voxel_hash.h"
#include "core/io/cloud_io.h"
#include "core/pipeline/process.h"
#include "core/sim/simulator.h"
#include "tests/bench/baselines.h"

namespace mapkeep {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

constexpr double kScanRateHz = 10.0;

double CpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_utime.tv_usec * 1e-6 + u.ru_stime.tv_sec + u.ru_stime.tv_usec * 1e-6;
}

// Resets the kernel's peak-RSS counter (VmHWM) so the next reading is this run's own peak.
bool ResetPeakRss() {
  std::FILE* f = std::fopen("/proc/self/clear_refs", "w");
  if (!f) return false;
  const bool ok = std::fputs("5", f) >= 0;
  return std::fclose(f) == 0 && ok;
}
double PeakRssGb() { return static_cast<double>(pipeline::PeakRssBytes()) / (1024.0 * 1024.0 * 1024.0); }

struct Options {
  sim::SitePreset preset = sim::SitePreset::kBlock;
  std::vector<int> beams = {32, 64, 128};
  std::vector<int> scans = {60};
  std::vector<bool> guess = {true, false};
  std::vector<int> sweep = {1, 4, 16};
  int sweep_beams = 32;
  int sweep_scans = 60;
  int prior_scans = 60;
  bool baselines = true;
  bool do_sweep = true;
  double azimuth_deg = 0.4;
  std::string tmp = "";
  bool on_disk = false;
  bool keep_sessions = false;
};

std::vector<std::string> Split(const std::string& s) {
  std::vector<std::string> out;
  size_t b = 0;
  while (b <= s.size()) {
    const size_t e = std::min(s.find(',', b), s.size());
    if (e > b) out.push_back(s.substr(b, e - b));
    b = e + 1;
  }
  return out;
}

std::string F(double v, int prec = 2) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", prec, v);
  return b;
}
std::string Mpts(size_t n) { return F(static_cast<double>(n) / 1e6, 2) + " M"; }

sim::LidarParams Lidar(int beams, const Options& o) {
  sim::LidarParams l;
  l.beams = beams;
  l.azimuth_resolution_deg = o.azimuth_deg;
  return l;
}

// A simulated session as the pipeline reads it (session frame, scans with poses) and as the
// baselines need it (map frame with true poses, the sensor origin of every point).
struct Session {
  pipeline::MapInput input;
  PointCloud cloud_map;
  std::vector<Eigen::Vector3f> origins;
  std::vector<Eigen::Vector3f> sensor_positions;
  size_t scans = 0;
  double sim_seconds = 0.0;
};

Result<Session> MakeSession(const sim::World& world, int epoch, int scans, const sim::LidarParams& lidar,
                            bool map_frame) {
  const auto t0 = Clock::now();
  sim::SessionParams sp;
  sp.epoch = epoch;
  sp.seed = 7 + static_cast<uint64_t>(epoch);
  sp.num_scans = scans;
  sp.route_start_m = 0.0;  // prior and session start at the same place: the session revisits the map
  if (map_frame) {  // the prior: its frame is the map frame
    sp.session_frame_at_start = false;
    sp.session_shift_max_m = 0.0;
    sp.session_yaw_max_deg = 0.0;
    sp.write_initial_guess = false;
  }
  auto sim_s = sim::SimulateSession(world, sp, lidar);
  if (!sim_s.ok()) return sim_s.status();
  sim::SimSession& s = *sim_s;
  Session out;
  out.scans = s.scans.size();
  out.input.single_map = false;
  out.input.source = "epoch " + std::to_string(epoch);
  out.input.initial_guess = s.initial_guess;
  out.input.T_frame_scan = s.T_session_scan;
  out.input.scan_times_s = s.times_s;
  if (auto t = pipeline::ParseIsoTimeS(s.started_at); t.ok()) out.input.start_time_s = *t;
  size_t total = 0;
  for (const auto& sc : s.scans) total += sc.size();
  out.cloud_map.points.reserve(total);
  out.origins.reserve(total);
  for (const auto& p : s.SensorPositionsMap()) out.sensor_positions.push_back(p.cast<float>());
  for (size_t i = 0; i < s.scans.size(); ++i) {
    PointCloud sc = std::move(s.scans[i]);
    const Isometry3d T_map_scan = s.T_map_session * s.T_session_scan_true[i];
    const Eigen::Isometry3f Tf = T_map_scan.cast<float>();
    for (const auto& p : sc.points) out.cloud_map.points.push_back(Tf * p);
    out.origins.insert(out.origins.end(), sc.size(), T_map_scan.translation().cast<float>());
    sc.instance.clear();  // a recorded session has no instance ids
    sc.scan_index.assign(sc.size(), static_cast<uint32_t>(i));
    TransformInPlace(sc, s.T_session_scan[i]);
    out.input.cloud.Append(sc);
    s.states[i].clear();
    s.states[i].shrink_to_fit();
    s.true_labels[i].clear();
    s.true_labels[i].shrink_to_fit();
  }
  out.input.points_read = out.input.cloud.size();
  out.sim_seconds = Since(t0);
  return out;
}

// The prior as a map (store version): epoch 0 in the map frame, 0.05 m voxels, label kept.
pipeline::MapInput PriorMap(const Session& epoch0, int tiles, double tile_step_m) {
  PointCloud cloud = epoch0.input.cloud;  // epoch 0's session frame is the map frame
  cloud.scan_index.clear();
  cloud.instance.clear();
  PointCloud base = VoxelDownsample(cloud, 0.05f);
  PointCloud out;
  const int side = static_cast<int>(std::lround(std::sqrt(static_cast<double>(tiles))));
  out.Reserve(base.size() * static_cast<size_t>(tiles));
  for (int t = 0; t < tiles; ++t) {
    const Eigen::Vector3f shift(static_cast<float>((t % side) * tile_step_m),
                                static_cast<float>((t / side) * tile_step_m), 0.f);
    PointCloud c = base;
    for (auto& p : c.points) p += shift;
    out.Append(c);
  }
  pipeline::MapInput m = pipeline::MapInputFromCloud(std::move(out), "prior x" + std::to_string(tiles));
  m.start_time_s = epoch0.input.start_time_s;
  return m;
}

struct RunResult {
  bool ok = false;
  std::string error;
  double wall_s = 0.0, cpu_s = 0.0, peak_gb = 0.0;
  std::vector<pipeline::StageTiming> stages;  // RunProcess's + write
  size_t lifelong_points = 0;
  bool guess_used = false;
  std::string align_path;
  size_t chunks = 0;             // 0 = not streamed
  size_t peak_points_held = 0;
};

// `session` in memory, or (session_dir non-empty) a session directory read as `mapkeep process`
// reads it; with no guess, `no_guess` drops the session's initial guess.
RunResult RunMapkeep(const pipeline::MapInput& prior, const pipeline::MapInput& session, const std::string& tmp,
                     const std::string& session_dir = "", bool no_guess = false) {
  RunResult r;
  pipeline::ProcessParams pp;
  const double cpu0 = CpuSeconds();
  const auto t0 = Clock::now();
  try {
    Result<pipeline::ProcessOutput> out = Status::Internal("not run");
    double read_s = -1.0;
    size_t read_points = 0;
    if (!session_dir.empty()) {
      auto ss = pipeline::LoadSessionForProcess(session_dir, pp);
      read_s = Since(t0);
      if (!ss.ok()) {
        out = ss.status();
      } else {
        read_points = ss->session_points;
        if (no_guess) ss->input.initial_guess.reset();
        out = pipeline::RunProcess(prior, *ss, pp);
      }
    } else if (pp.stream_chunk_points > 0 && session.cloud.size() > pp.stream_chunk_points) {
      auto ss = pipeline::ReadSessionForProcess(pipeline::StreamOf(session), pp);
      out = ss.ok() ? pipeline::RunProcess(prior, *ss, pp) : Result<pipeline::ProcessOutput>(ss.status());
    } else {
      out = pipeline::RunProcess(prior, session, pp);
    }
    if (!out.ok()) {
      r.error = out.status().ToString();
    } else {
      if (read_s >= 0) r.stages.push_back({"read", read_s, read_points, read_s > 0 ? read_points / read_s : 0.0});
      r.stages.insert(r.stages.end(), out->report.timings.begin(), out->report.timings.end());
      r.chunks = out->report.stream_chunks;
      r.peak_points_held = out->report.peak_points_held;
      const auto tw = Clock::now();
      size_t written = 0;
      Status st;
      for (const auto& [name, cloud] : {std::pair<const char*, const PointCloud*>{"static_prior.pcd", &out->static_prior},
                                        {"static_session.pcd", &out->static_session},
                                        {"lifelong_map.pcd", &out->lifelong_map},
                                        {"delta_map.pcd", &out->delta_map}}) {
        if (st.ok()) st = io::WritePcd((fs::path(tmp) / name).string(), *cloud);
        written += cloud->size();
      }
      const double ws = Since(tw);
      r.stages.push_back({"write", ws, written, ws > 0 ? written / ws : 0.0});
      if (!st.ok()) r.error = "write: " + st.ToString();
      r.ok = st.ok();
      r.lifelong_points = out->lifelong_map.size();
      // The aligner's own path (guess, coarse, ...), after place recognition when it was tried.
      r.align_path = out->report.locate.tried ? (out->report.locate.accepted ? "located" : "coarse search")
                                              : out->report.alignment.path;
    }
  } catch (const std::bad_alloc&) {
    r.error = "out of memory (std::bad_alloc)";
  }
  r.wall_s = Since(t0);
  r.cpu_s = CpuSeconds() - cpu0;
  r.peak_gb = PeakRssGb();
  return r;
}

struct BaselineRun {
  std::string name;
  double wall_s = 0.0, cpu_s = 0.0, peak_gb = 0.0;
  size_t points = 0;
  std::string error;
};

std::vector<BaselineRun> RunBaselines(const PointCloud& prior_map, const Session& s) {
  std::vector<BaselineRun> out;
  for (int b = 0; b < 2; ++b) {
    BaselineRun r;
    r.name = b == 0 ? "ray carving" : "set difference";
    ResetPeakRss();
    const double cpu0 = CpuSeconds();
    const auto t0 = Clock::now();
    try {
      bench::BaselineOutput bo;
      if (b == 0) {
        bo = bench::RayCarvingBaseline(prior_map, s.cloud_map, s.origins);
      } else {
        bench::ObservedRegion region;
        region.sensor_positions = s.sensor_positions;
        bo = bench::SetDifferenceBaseline(prior_map, s.cloud_map, region);
      }
      r.points = bo.map.size();
    } catch (const std::bad_alloc&) {
      r.error = "out of memory";
    }
    r.wall_s = Since(t0);
    r.cpu_s = CpuSeconds() - cpu0;
    r.peak_gb = PeakRssGb();
    out.push_back(r);
  }
  return out;
}

double StageSeconds(const RunResult& r, const std::string& stage) {
  double s = 0.0;
  bool found = false;
  for (const auto& t : r.stages)
    if (t.stage == stage) s += t.seconds, found = true;
  return found ? s : -1.0;
}

std::string Rtf(double recording_s, double seconds) {
  if (seconds < 0) return "-";
  if (seconds <= 0) return "inf";
  return F(recording_s / seconds, 2) + " (" + F(seconds, 1) + " s)";
}

void PrintThroughputHeader(const std::vector<std::string>& stages, bool with_guess_column) {
  std::printf("| sensor | scans | recording (s) | session points | prior points |%s wall (s) | RTF |",
              with_guess_column ? " guess |" : "");
  for (const auto& s : stages) std::printf(" %s RTF (s) |", s.c_str());
  std::printf(" CPU (s) | CPU / wall | peak RSS (GB) |\n|");
  const size_t cols = 10 + (with_guess_column ? 1 : 0) + stages.size();
  for (size_t i = 0; i < cols; ++i) std::printf("---|");
  std::printf("\n");
}

void PrintThroughputRow(const std::vector<std::string>& stages, int beams, size_t scans, size_t session_points,
                        size_t prior_points, const std::string* guess, const RunResult& r) {
  const double rec = static_cast<double>(scans) / kScanRateHz;
  std::printf("| %d beams | %zu | %.1f | %s | %s |", beams, scans, rec, Mpts(session_points).c_str(),
              Mpts(prior_points).c_str());
  if (guess) std::printf(" %s |", guess->c_str());
  if (!r.ok) {
    std::printf(" %.1f | FAILED: %s |", r.wall_s, r.error.c_str());
    for (size_t i = 0; i < stages.size(); ++i) std::printf(" |");
    std::printf(" %.1f | %.2f | %.2f |\n", r.cpu_s, r.wall_s > 0 ? r.cpu_s / r.wall_s : 0.0, r.peak_gb);
    return;
  }
  std::printf(" %.1f | **%s** |", r.wall_s, F(rec / r.wall_s, 2).c_str());
  for (const auto& s : stages) std::printf(" %s |", Rtf(rec, StageSeconds(r, s)).c_str());
  std::printf(" %.1f | %.2f | %.2f |\n", r.cpu_s, r.wall_s > 0 ? r.cpu_s / r.wall_s : 0.0, r.peak_gb);
  std::fflush(stdout);
}

// The stages to print: RunProcess's current ones in its order, then write.
std::vector<std::string> StageNames(const std::vector<RunResult>& runs) {
  std::vector<std::string> names;
  for (const auto& r : runs)
    for (const auto& t : r.stages)
      if (std::find(names.begin(), names.end(), t.stage) == names.end()) names.push_back(t.stage);
  if (names.empty()) names = {"align", "session map", "persistence", "change+update", "write"};
  return names;
}

int Run(const Options& o) {
  const auto t_all = Clock::now();
  const bool reset_ok = ResetPeakRss();
  std::string tmp = o.tmp;
  if (tmp.empty()) tmp = (fs::temp_directory_path() / ("throughput_bench_" + std::to_string(::getpid()))).string();
  std::error_code ec;
  fs::create_directories(tmp, ec);
  std::printf("## Throughput (issue 22): `throughput_bench");
  std::printf("`\n\nWorld: %s preset, seed 1; prior = epoch 0 (%d scans, same sensor, map frame, 0.05 m voxels, "
              "given as a map); session = epoch 1; scans at %.0f Hz, azimuth %.2f deg; hardware threads %u. "
              "Peak RSS %s.\n\n",
              sim::SitePresetName(o.preset), o.prior_scans, kScanRateHz, o.azimuth_deg,
              std::thread::hardware_concurrency(),
              reset_ok ? "per run (VmHWM reset before each)" : "= the process's peak so far (VmHWM reset refused)");
  sim::WorldParams wp;
  wp.preset = o.preset;
  wp.seed = 1;
  wp.num_epochs = 2;
  auto world = sim::GenerateWorld(wp);
  if (!world.ok()) return std::fprintf(stderr, "world: %s\n", world.status().ToString().c_str()), 1;
  const double tile_step_m = std::max(world->extent_m.sizes().x(), world->extent_m.sizes().y()) + 1000.0;

  struct Case {
    int beams;
    size_t scans;
    size_t session_points, prior_points;
    std::string guess;
    RunResult r;
  };
  std::vector<Case> cases;
  struct BaseCase {
    int beams;
    size_t scans;
    std::vector<BaselineRun> runs;
  };
  std::vector<BaseCase> base_cases;
  // --on-disk: simulate, write the session directory, free the simulation, process from disk.
  auto cases_on_disk = [&](int beams, int scans, const sim::LidarParams& lidar, const pipeline::MapInput& prior) {
    std::fprintf(stderr, "throughput_bench: %d beams, %d scans: simulating and writing\n", beams, scans);
    const std::string dir = (fs::path(tmp) / ("session_" + std::to_string(beams) + "b_" + std::to_string(scans))).string();
    size_t points = 0;
    size_t n = 0;
    {
      sim::SessionParams sp;
      sp.epoch = 1;
      sp.seed = 8;
      sp.num_scans = scans;
      sp.route_start_m = 0.0;
      auto sim_s = sim::SimulateSession(*world, sp, lidar);
      if (!sim_s.ok()) {
        Case c{beams, static_cast<size_t>(scans), 0, prior.cloud.size(), "-", {}};
        c.r.error = sim_s.status().ToString();
        cases.push_back(c);
        return;
      }
      for (auto& sc : sim_s->scans) sc.instance.clear();  // a recorded session has no instance ids
      sim::WriteParams wr;
      wr.write_static_map = false;
      wr.write_changed_surfaces = false;
      const Status st = sim::WriteSimulatedSession(dir, *world, *sim_s, wr);
      if (!st.ok()) {
        Case c{beams, static_cast<size_t>(scans), 0, prior.cloud.size(), "-", {}};
        c.r.error = "write: " + st.ToString();
        cases.push_back(c);
        return;
      }
      points = sim_s->num_points();
      n = sim_s->scans.size();
    }
    malloc_trim(0);  // the simulation's memory back to the system before the run is measured
    for (bool g : o.guess) {
      ResetPeakRss();
      std::fprintf(stderr, "throughput_bench: %d beams, %d scans, %s guess: RunProcess from %s\n", beams, scans,
                   g ? "with" : "no", dir.c_str());
      Case c{beams, n, points, prior.cloud.size(), g ? "yes" : "no", {}};
      c.r = RunMapkeep(prior, pipeline::MapInput(), tmp, dir, !g);
      c.guess = std::string(g ? "yes" : "no") + (c.r.ok ? " (" + c.r.align_path + ")" : "") + ", from disk";
      if (c.r.chunks) c.guess += ", " + std::to_string(c.r.chunks) + " chunks";
      cases.push_back(std::move(c));
      malloc_trim(0);
    }
    if (!o.keep_sessions) fs::remove_all(dir, ec);
  };
  for (int beams : o.beams) {
    const sim::LidarParams lidar = Lidar(beams, o);
    auto prior_s = MakeSession(*world, 0, o.prior_scans, lidar, true);
    if (!prior_s.ok()) return std::fprintf(stderr, "prior: %s\n", prior_s.status().ToString().c_str()), 1;
    const pipeline::MapInput prior = PriorMap(*prior_s, 1, tile_step_m);
    prior_s->input.cloud.Clear();
    if (o.keep_sessions) {
      const Status st = io::WritePcd((fs::path(tmp) / ("prior_" + std::to_string(beams) + "b.pcd")).string(), prior.cloud);
      if (!st.ok()) return std::fprintf(stderr, "prior: %s\n", st.ToString().c_str()), 1;
    }
    for (int scans : o.scans) {
      if (o.on_disk) {
        cases_on_disk(beams, scans, lidar, prior);
        continue;
      }
      std::fprintf(stderr, "throughput_bench: %d beams, %d scans: simulating\n", beams, scans);
      Result<Session> s = Status::Internal("not run");
      try {
        s = MakeSession(*world, 1, scans, lidar, false);
      } catch (const std::bad_alloc&) {
        s = Status::Internal("out of memory while simulating");
      }
      if (!s.ok()) {
        Case c{beams, static_cast<size_t>(scans), 0, prior.cloud.size(), "-", {}};
        c.r.error = s.status().ToString() + ", peak RSS " + F(PeakRssGb(), 1) + " GB";
        cases.push_back(c);
        continue;
      }
      for (bool g : o.guess) {
        pipeline::MapInput in = s->input;  // copy: the run must not see the other run's state
        if (!g) in.initial_guess.reset();
        ResetPeakRss();
        std::fprintf(stderr, "throughput_bench: %d beams, %d scans, %s guess: RunProcess\n", beams, scans,
                     g ? "with" : "no");
        Case c{beams, s->scans, in.cloud.size(), prior.cloud.size(), g ? "yes" : "no", {}};
        c.r = RunMapkeep(prior, in, tmp);
        c.guess = std::string(g ? "yes" : "no") + (c.r.ok ? " (" + c.r.align_path + ")" : "");
        if (c.r.chunks) c.guess += ", " + std::to_string(c.r.chunks) + " chunks";
        cases.push_back(std::move(c));
      }
      if (o.baselines) base_cases.push_back({beams, s->scans, RunBaselines(prior.cloud, *s)});
    }
  }
  {
    std::vector<RunResult> rs;
    for (const auto& c : cases) rs.push_back(c.r);
    const std::vector<std::string> stages = StageNames(rs);
    std::printf("### End to end, per sensor and session length\n\n");
    PrintThroughputHeader(stages, true);
    for (const auto& c : cases)
      PrintThroughputRow(stages, c.beams, c.scans, c.session_points, c.prior_points, &c.guess, c.r);
    std::printf("\n");
  }
  if (!base_cases.empty()) {
    std::printf("### Baselines on the same input (session in the map frame with true poses)\n\n");
    std::printf("| sensor | scans | method | wall (s) | RTF | CPU (s) | CPU / wall | peak RSS (GB) | map points |\n"
                "|---|---|---|---|---|---|---|---|---|\n");
    for (const auto& b : base_cases)
      for (const auto& r : b.runs) {
        const double rec = static_cast<double>(b.scans) / kScanRateHz;
        std::printf("| %d beams | %zu | %s | %.1f | %s | %.1f | %.2f | %.2f | %s |\n", b.beams, b.scans, r.name.c_str(),
                    r.wall_s, r.error.empty() ? F(rec / std::max(r.wall_s, 1e-9), 2).c_str() : r.error.c_str(),
                    r.cpu_s, r.wall_s > 0 ? r.cpu_s / r.wall_s : 0.0, r.peak_gb, Mpts(r.points).c_str());
      }
    std::printf("\n");
  }

  if (o.do_sweep && !o.sweep.empty()) {
    const sim::LidarParams lidar = Lidar(o.sweep_beams, o);
    auto prior_s = MakeSession(*world, 0, o.prior_scans, lidar, true);
    auto s = MakeSession(*world, 1, o.sweep_scans, lidar, false);
    if (!prior_s.ok() || !s.ok()) return std::fprintf(stderr, "sweep: simulation failed\n"), 1;
    std::printf("### Map-size sweep: the same session (%d beams, %d scans, with guess) against the prior tiled "
                "k times (copies %.0f m apart)\n\n",
                o.sweep_beams, o.sweep_scans, tile_step_m);
    std::vector<RunResult> rs;
    std::vector<size_t> prior_points;
    std::vector<std::vector<BaselineRun>> base;
    for (int k : o.sweep) {
      std::fprintf(stderr, "throughput_bench: sweep %dx\n", k);
      const pipeline::MapInput prior = PriorMap(*prior_s, k, tile_step_m);
      prior_points.push_back(prior.cloud.size());
      ResetPeakRss();
      rs.push_back(RunMapkeep(prior, s->input, tmp));
      if (o.baselines) base.push_back(RunBaselines(prior.cloud, *s));
    }
    const std::vector<std::string> stages = StageNames(rs);
    std::printf("| map size | prior points | wall (s) | RTF |");
    for (const auto& st : stages) std::printf(" %s (s) |", st.c_str());
    std::printf(" CPU / wall | peak RSS (GB) |");
    if (o.baselines) std::printf(" ray carving wall (s) / RSS (GB) | set difference wall (s) / RSS (GB) |");
    std::printf("\n|");
    for (size_t i = 0; i < 6 + stages.size() + (o.baselines ? 2 : 0); ++i) std::printf("---|");
    std::printf("\n");
    const double rec = static_cast<double>(s->scans) / kScanRateHz;
    for (size_t i = 0; i < rs.size(); ++i) {
      const RunResult& r = rs[i];
      std::printf("| %dx | %s | %.1f | %s |", o.sweep[i], Mpts(prior_points[i]).c_str(), r.wall_s,
                  r.ok ? F(rec / r.wall_s, 2).c_str() : ("FAILED: " + r.error).c_str());
      for (const auto& st : stages) {
        const double v = StageSeconds(r, st);
        std::printf(" %s |", v < 0 ? "-" : F(v, 1).c_str());
      }
      std::printf(" %.2f | %.2f |", r.wall_s > 0 ? r.cpu_s / r.wall_s : 0.0, r.peak_gb);
      if (o.baselines)
        for (const auto& b : base[i]) std::printf(" %.1f / %.2f |", b.wall_s, b.peak_gb);
      std::printf("\n");
    }
    std::printf("\n");
  }
  if (!o.keep_sessions) fs::remove_all(tmp, ec);
  std::printf("run time %.0f s (simulation included), process peak RSS %.2f GB\n\n", Since(t_all), PeakRssGb());
  return 0;
}

}  // namespace
}  // namespace mapkeep

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  using namespace mapkeep;
  Options o;
  auto ints = [](const std::string& s) {
    std::vector<int> v;
    for (const auto& x : Split(s)) v.push_back(std::atoi(x.c_str()));
    return v;
  };
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--quick") {
      o.beams = {32};
      o.scans = {60};
      o.sweep = {1, 4};
    } else if (a == "--smoke") {  // ctest: every code path once, small
      o.beams = {32};
      o.scans = {10};
      o.guess = {true};
      o.prior_scans = 10;
      o.sweep = {1, 4};
      o.sweep_scans = 10;
      o.azimuth_deg = 0.8;
    } else if (a == "--beams") {
      o.beams = ints(next());
    } else if (a == "--scans") {
      o.scans = ints(next());
    } else if (a == "--prior-scans") {
      o.prior_scans = std::atoi(next().c_str());
    } else if (a == "--guess") {
      const std::string v = next();
      if (v == "both") o.guess = {true, false};
      else if (v == "yes") o.guess = {true};
      else if (v == "no") o.guess = {false};
      else return std::fprintf(stderr, "--guess: expected both, yes or no\n"), 2;
    } else if (a == "--sweep") {
      o.sweep = ints(next());
    } else if (a == "--sweep-beams") {
      o.sweep_beams = std::atoi(next().c_str());
    } else if (a == "--sweep-scans") {
      o.sweep_scans = std::atoi(next().c_str());
    } else if (a == "--no-sweep") {
      o.do_sweep = false;
    } else if (a == "--no-baselines") {
      o.baselines = false;
    } else if (a == "--azimuth") {
      o.azimuth_deg = std::atof(next().c_str());
    } else if (a == "--preset") {
      auto p = sim::ParseSitePreset(next());
      if (!p.ok()) return std::fprintf(stderr, "%s\n", p.status().message().c_str()), 2;
      o.preset = *p;
    } else if (a == "--tmp") {
      o.tmp = next();
    } else if (a == "--on-disk") {
      o.on_disk = true;
      o.baselines = false;
    } else if (a == "--keep-sessions") {
      o.keep_sessions = true;
    } else {
      std::fprintf(stderr,
                   "usage: throughput_bench [--quick] [--smoke] [--beams 32,64,128] [--scans 60,600,6000] "
                   "[--guess both|yes|no] [--sweep 1,4,16,64] [--sweep-beams B] [--sweep-scans N] "
                   "[--prior-scans N] [--no-sweep] [--no-baselines] [--azimuth DEG] [--preset NAME] [--tmp DIR] "
                   "[--on-disk] [--keep-sessions]\n");
      return 2;
    }
  }
  for (int k : o.sweep) {
    const int side = static_cast<int>(std::lround(std::sqrt(static_cast<double>(k))));
    if (k < 1 || side * side != k) return std::fprintf(stderr, "--sweep: sizes must be squares (1,4,16,64)\n"), 2;
  }
  return Run(o);
}
