#pragma once
// The simulate step, shared by `mapkeep simulate` and `mapkeep demo`.

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "client/cli.h"
#include "core/sim/simulator.h"

namespace mapkeep::cli {

struct SimulateOptions {
  std::string preset = "block";
  uint64_t seed = 1;
  int epochs = 3;
  std::string out;              // writes out/epoch_00, out/epoch_01, ...
  int scans = 30;
  int beams = 32;
  /// Sensor model (sim::LidarPreset: uniform16..128, vlp16, vlp32c, hdl64e, os128); empty =
  /// even spacing with `beams`.
  std::string sensor;
  double label_noise = 0.02;
  double object_confusion = 0.05;  // share of objects whose points all get a wrong class
  double azimuth_resolution_deg = 0.4;
  double scan_spacing_m = 2.0;
  double surface_spacing_m = 0.0;  // gt/static_map.ply sample spacing; 0 = by preset
                                   // (block 0.1, campus/town 0.2, district 0.5 m)
  /// Sessions after the first in a frame turned by any yaw and shifted up to 20 m, without
  /// initial_guess in session.json (place recognition's case).
  bool no_guess = false;
};

struct EpochSummary {
  int epoch = 0;
  std::string dir;
  size_t scans = 0, points = 0;
  size_t points_by_state[3] = {0, 0, 0};
  std::vector<std::string> changes;  // "demolished building 12", ...
  double simulate_s = 0.0, write_s = 0.0;
};

struct SimulateSummary {
  std::string preset;
  uint64_t seed = 0;
  int epochs = 0;
  std::string out;
  size_t objects = 0;
  double extent_m[4] = {0, 0, 0, 0};
  double generate_s = 0.0, total_s = 0.0;
  // (kind, class name) -> per epoch {static, quasi-static, dynamic} object counts
  nlohmann::json objects_json;
  std::vector<EpochSummary> per_epoch;
};

/// Generates the site and writes one session directory with gt/ per epoch.
Result<SimulateSummary> SimulateSite(const SimulateOptions& o, const Globals& g);
/// Human table (or JSON with g.json) on stdout.
void PrintSimulateSummary(const SimulateSummary& s, const Globals& g);
nlohmann::json SimulateSummaryJson(const SimulateSummary& s);

}  // namespace mapkeep::cli
