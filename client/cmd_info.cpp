// mapkeep info PATH [--json]: what a point-cloud file or a session directory holds.

#include <cstdio>
#include <filesystem>
#include <iostream>
#include <map>
#include <memory>
#include <sstream>

#include "client/cli.h"
#include "core/common/semantic.h"
#include "core/io/cloud_io.h"
#include "core/io/session.h"

namespace mapkeep::cli {
namespace {

struct InfoOpts {
  std::string path;
};

std::string Fmt(double v, int prec = 3) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.*f", prec, v);
  return buf;
}

std::vector<std::string> FieldNames(FieldMask mask) {
  std::vector<std::string> names = {"x", "y", "z"};
  for (Field f : AllFields())
    if (HasField(mask, f)) names.push_back(FieldName(f));
  return names;
}

std::string Join(const std::vector<std::string>& v) {
  std::string out;
  for (const auto& s : v) out += (out.empty() ? "" : " ") + s;
  return out;
}

nlohmann::json BoundsJson(const Eigen::AlignedBox3d& b) {
  if (b.isEmpty()) return nullptr;
  return {{"min", {b.min().x(), b.min().y(), b.min().z()}},
          {"max", {b.max().x(), b.max().y(), b.max().z()}}};
}

std::string BoundsText(const Eigen::AlignedBox3d& b) {
  if (b.isEmpty()) return "(empty)";
  const Eigen::Vector3d d = b.diagonal();
  return "[" + Fmt(b.min().x()) + ", " + Fmt(b.min().y()) + ", " + Fmt(b.min().z()) + "] .. [" +
         Fmt(b.max().x()) + ", " + Fmt(b.max().y()) + ", " + Fmt(b.max().z()) + "]  (" +
         Fmt(d.x(), 1) + " x " + Fmt(d.y(), 1) + " x " + Fmt(d.z(), 1) + " m)";
}

nlohmann::json ClassesJson(const std::map<uint16_t, size_t>& counts) {
  nlohmann::json arr = nlohmann::json::array();
  for (const auto& [id, n] : counts)
    arr.push_back({{"id", id}, {"name", semantic::ClassName(id)}, {"points", n}});
  return arr;
}

void PrintClasses(const std::map<uint16_t, size_t>& counts, size_t total) {
  if (counts.empty()) return;
  Table t({"class", "id", "points", "share"});
  for (const auto& [id, n] : counts)
    t.Row({semantic::ClassName(id), std::to_string(id), std::to_string(n),
           Fmt(100.0 * static_cast<double>(n) / static_cast<double>(std::max<size_t>(1, total)), 1) + " %"});
  std::cout << "\n" << t.ToString();
}

int InfoFile(const InfoOpts& o, const Globals& g) {
  io::ReadReport rep;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  const std::string ext = std::filesystem::path(o.path).extension().string();
  Result<PointCloud> r = (ext == ".las" || ext == ".LAS") ? io::ReadLas(o.path, &rep, &origin)
                                                          : io::ReadCloud(o.path, &rep);
  if (!r.ok()) return PrintError(g, r.status());
  const PointCloud& c = *r;
  std::map<uint16_t, size_t> classes;
  for (uint16_t l : c.label) ++classes[l];
  const Eigen::AlignedBox3d bounds =
      c.empty() ? Eigen::AlignedBox3d() : Eigen::AlignedBox3d(c.Bounds().cast<double>());
  if (g.json) {
    nlohmann::json j = {{"path", o.path},
                        {"kind", "file"},
                        {"points", c.size()},
                        {"points_in_file", rep.points_in_file},
                        {"dropped_non_finite", rep.dropped_non_finite},
                        {"fields", FieldNames(c.fields())},
                        {"fields_in_file", rep.fields_in_file},
                        {"skipped_fields", rep.skipped_fields},
                        {"warnings", rep.warnings},
                        {"bounds", BoundsJson(bounds)},
                        {"classes", ClassesJson(classes)}};
    if (!origin.isZero()) j["origin_offset"] = {origin.x(), origin.y(), origin.z()};
    PrintJson(j);
    return 0;
  }
  std::cout << o.path << "\n"
            << "  points          " << c.size() << " (" << rep.points_in_file << " in file, "
            << rep.dropped_non_finite << " non-finite dropped)\n"
            << "  fields          " << Join(FieldNames(c.fields())) << "\n"
            << "  fields in file  " << Join(rep.fields_in_file) << "\n";
  if (!rep.skipped_fields.empty()) std::cout << "  skipped fields  " << Join(rep.skipped_fields) << "\n";
  std::cout << "  bounds          " << BoundsText(bounds) << "\n";
  if (!origin.isZero())
    std::cout << "  origin offset   " << Fmt(origin.x()) << " " << Fmt(origin.y()) << " "
              << Fmt(origin.z()) << " (subtracted from coordinates)\n";
  for (const auto& w : rep.warnings) std::cout << "  warning         " << w << "\n";
  PrintClasses(classes, c.size());
  return 0;
}

int InfoSession(const InfoOpts& o, const Globals& g) {
  auto s = io::OpenSession(o.path);
  if (!s.ok()) return PrintError(g, s.status());
  auto sum = io::SummarizeSession(*s);
  if (!sum.ok()) return PrintError(g, sum.status());
  const auto& m = s->meta;
  if (g.json) {
    nlohmann::json j = {{"path", o.path},
                        {"kind", s->single_map ? "single_map_session" : "session"},
                        {"format", m.format},
                        {"robot", m.robot},
                        {"started_at", m.started_at},
                        {"scans", sum->num_scans},
                        {"points", sum->total_points},
                        {"dropped_non_finite", sum->dropped_non_finite},
                        {"duration_s", sum->has_times ? nlohmann::json(sum->duration_s) : nlohmann::json(nullptr)},
                        {"has_labels", sum->has_labels},
                        {"has_scores", sum->has_scores},
                        {"fields", FieldNames(sum->fields)},
                        {"bounds_session", BoundsJson(sum->bounds_session)},
                        {"classes", ClassesJson(sum->class_counts)}};
    if (s->single_map) j["map_file"] = s->path;
    if (m.initial_guess) {
      const auto r16 = ToRowMajor16(*m.initial_guess);
      j["initial_guess"] = {{"T_map_session", std::vector<double>(r16.begin(), r16.end())}};
    } else {
      j["initial_guess"] = nullptr;
    }
    if (!m.sensor_json.empty()) {
      try {
        j["sensor"] = nlohmann::json::parse(m.sensor_json);
      } catch (const std::exception&) {
        j["sensor"] = m.sensor_json;
      }
    }
    PrintJson(j);
    return 0;
  }
  std::cout << o.path << (s->single_map ? "  (single-map session)" : "  (session)") << "\n";
  if (s->single_map && s->path != o.path) std::cout << "  map file        " << s->path << "\n";
  std::cout << "  robot           " << (m.robot.empty() ? "-" : m.robot) << "\n"
            << "  started at      " << (m.started_at.empty() ? "-" : m.started_at) << "\n"
            << "  scans           " << sum->num_scans << "\n"
            << "  points          " << sum->total_points << " (" << sum->dropped_non_finite
            << " non-finite dropped)\n"
            << "  duration        " << (sum->has_times ? Fmt(sum->duration_s) + " s" : "- (no times.txt)") << "\n"
            << "  labels          " << (sum->has_labels ? "yes" : "no") << "\n"
            << "  scores          " << (sum->has_scores ? "yes" : "no") << "\n"
            << "  fields          " << Join(FieldNames(sum->fields)) << "\n"
            << "  initial guess   "
            << (m.initial_guess ? ToString(*m.initial_guess) : std::string("-")) << "\n"
            << "  bounds          " << BoundsText(sum->bounds_session) << "\n";
  PrintClasses(sum->class_counts, sum->total_points);
  return 0;
}

int RunInfo(const InfoOpts& o, const Globals& g) {
  std::error_code ec;
  if (std::filesystem::is_directory(o.path, ec)) return InfoSession(o, g);
  if (!std::filesystem::exists(o.path, ec))
    return PrintError(g, Status::NotFound(o.path + ": no such file or directory"));
  return InfoFile(o, g);
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand(
      "info", "print what a point-cloud file (.pcd .ply .bin .las) or a session directory holds");
  auto opts = std::make_shared<InfoOpts>();
  cmd->add_option("path", opts->path, "file or session directory")->required();
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([opts, &g] { Exit(RunInfo(*opts, g)); });
}

const Registration kReg("info", Setup);

}  // namespace
}  // namespace mapkeep::cli
