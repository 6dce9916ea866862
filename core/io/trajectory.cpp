// TUM / KITTI trajectories and scans + trajectory -> session (trajectory.h).

#include "core/io/trajectory.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "core/io/cloud_io.h"
#include "core/io/io_internal.h"
#include "core/io/rosbag.h"
#include "core/io/session.h"

namespace mapkeep::io {
namespace {

namespace fs = std::filesystem;

// Epoch times above this are absolute (2001-09-09); below, relative (e.g. kiss-icp's indices).
constexpr double kEpochThresholdS = 1e9;

}  // namespace

Result<Trajectory> ReadTrajectory(const std::string& path, TrajectoryFormat format) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  Trajectory out;
  const auto* d = file.data();
  size_t pos = 0, line_no = 0;
  std::vector<std::string_view> toks;
  while (pos < file.size()) {
    size_t end = pos;
    while (end < file.size() && d[end] != '\n') ++end;
    std::string_view line(reinterpret_cast<const char*>(d + pos), end - pos);
    pos = end < file.size() ? end + 1 : end;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    internal::SplitWsInto(line, &toks);
    if (toks.empty() || toks[0][0] == '#') continue;
    const std::string where = path + ":" + std::to_string(line_no);
    if (format == TrajectoryFormat::kAuto) {
      if (toks.size() == 8)
        format = TrajectoryFormat::kTum;
      else if (toks.size() == 12)
        format = TrajectoryFormat::kKitti;
      else
        return Status::InvalidArgument(where + ": " + std::to_string(toks.size()) +
                                       " numbers; a TUM line has 8 (t x y z qx qy qz qw), a "
                                       "KITTI line 12 (3x4 row-major)");
    }
    const size_t want = format == TrajectoryFormat::kTum ? 8 : 12;
    if (toks.size() != want)
      return Status::InvalidArgument(where + ": " + std::to_string(toks.size()) + " numbers, " +
                                     (format == TrajectoryFormat::kTum ? "TUM" : "KITTI") +
                                     " needs " + std::to_string(want));
    double v[12];
    for (size_t k = 0; k < want; ++k)
      if (!internal::ParseDouble(toks[k], &v[k]) || !std::isfinite(v[k]))
        return Status::InvalidArgument(where + ": number " + std::to_string(k + 1) + " ('" +
                                       std::string(toks[k]) + "') is not a finite number");
    if (format == TrajectoryFormat::kKitti) {
      MAPKEEP_ASSIGN_OR_RETURN(Isometry3d T, FromRowMajor12(v, where));
      out.poses.push_back(T);
      continue;
    }
    Eigen::Quaterniond q(v[7], v[4], v[5], v[6]);
    const double norm = q.norm();
    if (std::fabs(norm - 1.0) > 1e-3)
      return Status::InvalidArgument(where + ": quaternion (qx qy qz qw) has norm " +
                                     std::to_string(norm) + ", not 1");
    if (!out.times_s.empty() && v[0] < out.times_s.back())
      return Status::InvalidArgument(where + ": time " + std::string(toks[0]) + " goes backwards");
    q.normalize();
    Isometry3d T = Isometry3d::Identity();
    T.linear() = q.toRotationMatrix();
    T.translation() = Eigen::Vector3d(v[1], v[2], v[3]);
    out.times_s.push_back(v[0]);
    out.poses.push_back(T);
  }
  if (out.poses.empty()) return Status::InvalidArgument(path + ": no poses");
  return out;
}

Result<size_t> ImportScansWithPoses(const ImportScansParams& p, const std::string& out_dir) {
  std::error_code ec;
  if (!fs::is_directory(p.scans_dir, ec))
    return Status::NotFound(p.scans_dir + ": no such directory of scans");
  std::vector<fs::path> scans;
  for (auto it = fs::directory_iterator(p.scans_dir, ec); !ec && it != fs::directory_iterator();
       it.increment(ec)) {
    std::error_code ec2;
    if (!it->is_regular_file(ec2)) continue;
    const std::string e = internal::Lower(it->path().extension().string());
    if (e == ".bin" || e == ".pcd" || e == ".ply") scans.push_back(it->path());
  }
  if (ec) return Status::IoError(p.scans_dir + ": cannot list: " + ec.message());
  if (scans.empty())
    return Status::InvalidArgument(p.scans_dir + ": holds no .bin/.pcd/.ply scans");
  std::sort(scans.begin(), scans.end());
  MAPKEEP_ASSIGN_OR_RETURN(Trajectory traj, ReadTrajectory(p.poses_path, p.format));
  if (traj.poses.size() != scans.size())
    return Status::InvalidArgument(p.poses_path + " has " + std::to_string(traj.poses.size()) +
                                   " poses, " + p.scans_dir + " has " +
                                   std::to_string(scans.size()) + " scans (one pose per scan)");
  fs::create_directories(out_dir + "/scans", ec);
  if (ec) return Status::IoError(out_dir + ": cannot create scans/: " + ec.message());
  for (size_t i = 0; i < scans.size(); ++i) {
    char stem[32];
    std::snprintf(stem, sizeof(stem), "%06zu", i);
    const std::string dst =
        out_dir + "/scans/" + stem + internal::Lower(scans[i].extension().string());
    MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadFileBytes(scans[i].string()));
    MAPKEEP_RETURN_IF_ERROR(WriteFileAtomic(dst, bytes.data(), bytes.size()));
  }
  MAPKEEP_RETURN_IF_ERROR(WriteKittiPoses(out_dir + "/poses.txt", traj.poses));
  SessionMeta meta;
  meta.robot = p.robot;
  if (!traj.times_s.empty()) {
    const double t0 = traj.times_s.front();
    std::string text;
    char buf[40];
    for (double t : traj.times_s) {
      std::snprintf(buf, sizeof(buf), "%.9f\n", t - t0);
      text += buf;
    }
    MAPKEEP_RETURN_IF_ERROR(WriteFileAtomic(out_dir + "/times.txt", text.data(), text.size()));
    if (t0 > kEpochThresholdS)
      meta.started_at = bag::IsoUtc(static_cast<int64_t>(std::llround(t0 * 1e9)));
  }
  MAPKEEP_RETURN_IF_ERROR(WriteSessionJson(out_dir + "/session.json", meta));
  return scans.size();
}

Status CopyAsSessionDirectory(const Session& s, const std::string& out_dir) {
  if (s.single_map)
    return Status::InvalidArgument(s.path + ": a single-map session is not a directory of scans");
  std::error_code ec;
  for (const char* sub : {"/scans", "/labels", "/scores"}) {
    fs::create_directories(out_dir + sub, ec);
    if (ec) return Status::IoError(out_dir + sub + ": cannot create: " + ec.message());
  }
  auto copy = [](const std::string& from, const std::string& to) -> Status {
    MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadFileBytes(from));
    return WriteFileAtomic(to, bytes.data(), bytes.size());
  };
  for (size_t i = 0; i < s.num_scans(); ++i) {
    char stem[32];
    std::snprintf(stem, sizeof(stem), "%06zu", i);
    const std::string ext = internal::Lower(fs::path(s.scan_files[i]).extension().string());
    MAPKEEP_RETURN_IF_ERROR(copy(s.scan_files[i], out_dir + "/scans/" + stem + ext));
    if (!s.label_files[i].empty())
      MAPKEEP_RETURN_IF_ERROR(copy(s.label_files[i], out_dir + "/labels/" + stem + ".label"));
    if (!s.score_files[i].empty())
      MAPKEEP_RETURN_IF_ERROR(copy(s.score_files[i], out_dir + "/scores/" + stem + ".bin"));
  }
  MAPKEEP_RETURN_IF_ERROR(WriteKittiPoses(out_dir + "/poses.txt", s.T_session_scan));
  if (!s.scan_times_s.empty()) {
    std::string text;
    char buf[40];
    for (double t : s.scan_times_s) {
      std::snprintf(buf, sizeof(buf), "%.9f\n", t);
      text += buf;
    }
    MAPKEEP_RETURN_IF_ERROR(WriteFileAtomic(out_dir + "/times.txt", text.data(), text.size()));
  }
  return WriteSessionJson(out_dir + "/session.json", s.meta);
}

}  // namespace mapkeep::io
