#pragma once
// The session format of docs/ARCHITECTURE.md: a directory (session.json, poses.txt, optional
// times.txt, scans/NNNNNN.{bin,pcd,ply}, optional labels/NNNNNN.label and scores/NNNNNN.bin),
// or a single map file (PCD/PLY/LAS with an optional label field).

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"
#include "core/io/cloud_io.h"

namespace mapkeep::io {

struct SessionMeta {
  std::string format = "mapkeep-session/1";
  std::string robot;
  std::string started_at;                     // ISO-8601
  std::optional<Isometry3d> initial_guess;    // T_map_session
  std::string sensor_json;                    // the "sensor" value as compact JSON ("" if absent)
  std::string extra_json;                     // other top-level keys as a compact JSON object
};

struct Session {
  std::string path;          // the directory or the map file
  bool single_map = false;   // true when the session is one map file
  SessionMeta meta;
  std::vector<Isometry3d> T_session_scan;  // one per scan (empty for single_map)
  std::vector<double> scan_times_s;        // one per scan, or empty
  std::vector<std::string> scan_files;     // absolute paths
  std::vector<std::string> label_files;    // same length as scan_files, "" where absent
  std::vector<std::string> score_files;    // same length as scan_files, "" where absent
  size_t num_scans() const { return scan_files.size(); }
};

/// A directory without session.json holding Scans/, optimized_poses.txt and optional times.txt
/// (the SC-LIO-SAM / LT-mapper saver layout) opens as a session as it is (trajectory.h).
/// Opens and validates the structure (counts of scans, poses, labels, times); does not read
/// the scans. Errors name the file and the problem ("poses.txt has 9 poses, scans/ has 10").
Result<Session> OpenSession(const std::string& path);

/// Scan i in its sensor frame with label/instance/confidence when present, timestamp set to
/// the scan time when times.txt exists (replacing per-point times of the file), scan_index = i.
/// Label/score count mismatches are errors; their counts refer to the points in the file, and
/// NaN/Inf points are dropped after they are attached (report->dropped_non_finite).
/// For a single-map session, i must be 0 and the map is returned.
Result<PointCloud> LoadScan(const Session& session, size_t i, ReadReport* report = nullptr);

struct AccumulateOptions {
  float voxel_size_m = 0.0f;  // 0 = keep every point
  float min_range_m = 0.0f;   // drop returns closer than this to the sensor
  float max_range_m = 0.0f;   // 0 = no limit
};
/// All scans transformed by T_session_scan into the session frame (for a single-map session:
/// the map itself), with scan_index per point.
Result<PointCloud> AccumulateSession(const Session& session, const AccumulateOptions& options = {},
                                     ReadReport* report = nullptr);

/// Writes a session directory (creates `dir`). labels/scores are written when the scans carry
/// label / confidence fields (label file value = label | instance << 16). `times_s` may be
/// empty. Scans are KITTI .bin (x y z intensity): other per-point fields (timestamp, change,
/// first/last seen) are not kept. Every file is written atomically.
Status WriteSession(const std::string& dir, const SessionMeta& meta,
                    const std::vector<PointCloud>& scans_sensor,
                    const std::vector<Isometry3d>& T_session_scan,
                    const std::vector<double>& times_s = {});

Status WriteSessionJson(const std::string& path, const SessionMeta& meta);
/// The session.json text WriteSessionJson writes (format, robot, started_at, initial_guess,
/// sensor, then the extra keys).
std::string SessionJsonText(const SessionMeta& meta);

/// What `mapkeep info` shows about a session: reads every scan once (one scan in memory at a
/// time) for its count and bounds; the session bounds are the union of the per-scan boxes
/// mapped by T_session_scan (a cheap, slightly conservative box).
struct SessionSummary {
  size_t num_scans = 0;
  size_t total_points = 0;          // after dropping non-finite points
  size_t dropped_non_finite = 0;
  double duration_s = 0.0;          // last - first of times.txt (0 without it)
  bool has_times = false;
  bool has_labels = false;          // any scan has a label file (or the map a label field)
  bool has_scores = false;
  FieldMask fields = 0;             // union over scans
  Eigen::AlignedBox3d bounds_session;
  std::map<uint16_t, size_t> class_counts;  // SemanticKITTI class -> points (empty w/o labels)
};
Result<SessionSummary> SummarizeSession(const Session& session);
Result<SessionMeta> ParseSessionJson(const std::string& text, const std::string& name);

}  // namespace mapkeep::io
