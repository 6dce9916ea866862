#pragma once
// Trajectories written by odometry tools, as session poses:
//  - TUM (`t x y z qx qy qz qw` per line, as kiss-icp, evo and most SLAM tools write it;
//    '#' comments allowed), t in seconds;
//  - KITTI (12 numbers, 3x4 row-major per line; no times).
// ImportScansWithPoses makes a session directory from a folder of scans and such a file.
// The SC-LIO-SAM / LT-mapper saver layout (Scans/*.pcd, optimized_poses.txt, times.txt) is
// opened directly by OpenSession (session.h).

#include <string>
#include <vector>

#include "core/common/status.h"
#include "core/common/transform.h"

namespace mapkeep::io {

struct Trajectory {
  std::vector<double> times_s;    // one per pose (TUM), or empty (KITTI)
  std::vector<Isometry3d> poses;  // T_world_sensor
};

enum class TrajectoryFormat { kAuto, kTum, kKitti };

/// kAuto: 8 numbers per line -> TUM, 12 -> KITTI. Errors name the file and line.
Result<Trajectory> ReadTrajectory(const std::string& path,
                                  TrajectoryFormat format = TrajectoryFormat::kAuto);

struct ImportScansParams {
  std::string scans_dir;  // .bin / .pcd / .ply, sorted by name
  std::string poses_path;
  TrajectoryFormat format = TrajectoryFormat::kAuto;
  std::string robot;
};

/// Writes out_dir as a session: scans copied as they are (scans/NNNNNN.ext), poses.txt, and
/// times.txt + started_at from TUM times (relative to the first pose). The number of poses must
/// equal the number of scans (the error says both). Returns the number of scans.
Result<size_t> ImportScansWithPoses(const ImportScansParams& params, const std::string& out_dir);

struct Session;  // session.h
/// Writes `session` (e.g. one opened from the SC-LIO-SAM saver layout) as a mapkeep session
/// directory at out_dir: scan, label and score files copied as they are, poses.txt, times.txt,
/// session.json. For uploading layouts that mapkeepd does not open itself.
Status CopyAsSessionDirectory(const Session& session, const std::string& out_dir);

}  // namespace mapkeep::io
