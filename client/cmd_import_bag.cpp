// mapkeep import-bag BAG --out SESSION_DIR: a ROS 2 recording (rosbag2 sqlite3 or MCAP) as a
// session directory; mapkeep import-session --scans DIR --poses FILE --out SESSION_DIR: scans
// plus a TUM/KITTI trajectory as a session.

#include <cstdio>
#include <filesystem>

#include "client/bag_db3.h"
#include "client/cli.h"
#include "core/io/rosbag.h"
#include "core/io/trajectory.h"

namespace mapkeep::cli {

/// Converts `bag_path` into a session at `out_dir` (used by import-bag and by upload).
Result<io::bag::ImportReport> ConvertBag(const std::string& bag_path,
                                         const io::bag::ImportParams& p, const std::string& out_dir,
                                         const Globals& g) {
  ProgressBar bar(g, "import " + std::filesystem::path(bag_path).filename().string());
  bar.Update(0.0, "reading bag");
  MAPKEEP_ASSIGN_OR_RETURN(auto source, OpenBagSource(bag_path));
  io::bag::ImportReport rep;
  MAPKEEP_RETURN_IF_ERROR(io::bag::ImportToSession(
      *source, p, out_dir, &rep, [&](double f) { bar.Update(f, "writing scans"); }));
  bar.Finish();
  return rep;
}

namespace {

using nlohmann::json;

struct BagOpts {
  std::string bag, out;
  io::bag::ImportParams params;
};

json ReportJson(const io::bag::ImportReport& r, const std::string& out) {
  return {{"session", out},
          {"points_topic", r.points_topic},
          {"pose_topic", r.pose_topic},
          {"clouds_in_bag", r.clouds_in_bag},
          {"scans", r.scans_written},
          {"points", r.points_written},
          {"dropped_non_finite", r.dropped_non_finite},
          {"ring", r.has_ring},
          {"point_time", r.has_point_time},
          {"sensor_frame", r.sensor_frame},
          {"extrinsic_from_tf_static", r.extrinsic_from_tf},
          {"warnings", r.warnings}};
}

int RunBag(const BagOpts& o, const Globals& g) {
  std::error_code ec;
  if (std::filesystem::exists(o.out + "/session.json", ec))
    return PrintError(g, Status::AlreadyExists(o.out + ": already holds a session"));
  auto rep = ConvertBag(o.bag, o.params, o.out, g);
  if (!rep.ok()) return PrintError(g, rep.status());
  if (g.json) {
    PrintJson(ReportJson(*rep, o.out));
    return 0;
  }
  for (const auto& w : rep->warnings) std::fprintf(stderr, "mapkeep: warning: %s\n", w.c_str());
  std::printf("wrote %s: %zu scans (%s points) from %s, poses from %s\n", o.out.c_str(),
              rep->scans_written, HumanCount(static_cast<double>(rep->points_written)).c_str(),
              rep->points_topic.c_str(), rep->pose_topic.c_str());
  return 0;
}

void SetupBag(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand(
      "import-bag", "convert a ROS 2 bag (sqlite3 .db3 or MCAP) to a session directory");
  auto o = std::make_shared<BagOpts>();
  cmd->add_option("bag", o->bag, "bag directory (metadata.yaml), .db3 or .mcap file")->required();
  cmd->add_option("--out", o->out, "session directory to write")->required();
  cmd->add_option("--points-topic", o->params.points_topic,
                  "PointCloud2 topic (default: the only one)");
  cmd->add_option("--pose-topic", o->params.pose_topic,
                  "Odometry / PoseStamped topic (default: the only one)");
  cmd->add_option("--frame-pair", o->params.frame_pair,
                  "poses from /tf as PARENT:CHILD, e.g. odom:base_link");
  cmd->add_option("--every", o->params.every, "keep every N-th cloud")->capture_default_str();
  cmd->add_option("--robot", o->params.robot, "session.json robot name (default: the bag's name)");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] { Exit(RunBag(*o, g)); });
}
const Registration kRegBag("io-10-import-bag", SetupBag);

struct SessionOpts {
  io::ImportScansParams params;
  std::string format = "auto", out;
};

int RunSession(const SessionOpts& o, const Globals& g) {
  io::ImportScansParams p = o.params;
  if (o.format == "tum")
    p.format = io::TrajectoryFormat::kTum;
  else if (o.format == "kitti")
    p.format = io::TrajectoryFormat::kKitti;
  else if (o.format != "auto")
    return PrintError(
        g, Status::InvalidArgument("--format must be kitti, tum or auto (got '" + o.format + "')"));
  std::error_code ec;
  if (std::filesystem::exists(o.out + "/session.json", ec))
    return PrintError(g, Status::AlreadyExists(o.out + ": already holds a session"));
  auto n = io::ImportScansWithPoses(p, o.out);
  if (!n.ok()) return PrintError(g, n.status());
  if (g.json)
    PrintJson({{"session", o.out}, {"scans", *n}});
  else
    std::printf("wrote %s: %zu scans with poses from %s\n", o.out.c_str(), *n,
                p.poses_path.c_str());
  return 0;
}

void SetupSession(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("import-session",
                                 "make a session directory from scans and a TUM/KITTI trajectory");
  auto o = std::make_shared<SessionOpts>();
  cmd->add_option("--scans", o->params.scans_dir,
                  "directory of scans (.bin .pcd .ply), sorted by name")
      ->required();
  cmd->add_option("--poses", o->params.poses_path,
                  "trajectory: TUM (t x y z qx qy qz qw) or KITTI (12 numbers)")
      ->required();
  cmd->add_option("--format", o->format, "kitti, tum or auto (by the numbers per line)")
      ->capture_default_str();
  cmd->add_option("--out", o->out, "session directory to write")->required();
  cmd->add_option("--robot", o->params.robot, "session.json robot name");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] { Exit(RunSession(*o, g)); });
}
const Registration kRegSession("io-11-import-session", SetupSession);

}  // namespace
}  // namespace mapkeep::cli
