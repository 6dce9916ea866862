// The session directory format (docs/ARCHITECTURE.md): open, load, accumulate, write.

#include "core/io/session.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <system_error>

#include <nlohmann/json.hpp>

#include "core/common/voxel_hash.h"
#include "core/io/io_internal.h"
#include "core/io/rosbag.h"

namespace mapkeep::io {
namespace {

namespace fs = std::filesystem;

bool IsRegularFile(const std::string& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}
bool IsDirectory(const std::string& p) {
  std::error_code ec;
  return fs::is_directory(p, ec);
}

std::string Ext(const std::string& name) {
  const size_t dot = name.find_last_of('.');
  return dot == std::string::npos ? "" : internal::Lower(name.substr(dot));
}
std::string Stem(const std::string& name) {
  const size_t dot = name.find_last_of('.');
  return dot == std::string::npos ? name : name.substr(0, dot);
}

// Regular files in `dir` (sorted by name) whose extension is in `exts`.
Result<std::vector<std::string>> ListFiles(const std::string& dir,
                                           std::initializer_list<const char*> exts) {
  std::vector<std::string> names;
  std::error_code ec;
  fs::directory_iterator it(dir, ec);
  if (ec) return Status::IoError(dir + ": cannot list: " + ec.message());
  for (; it != fs::directory_iterator(); it.increment(ec)) {
    if (ec) return Status::IoError(dir + ": cannot list: " + ec.message());
    std::error_code ec2;
    if (!it->is_regular_file(ec2)) continue;
    const std::string name = it->path().filename().string();
    const std::string e = Ext(name);
    for (const char* x : exts)
      if (e == x) names.push_back(name);
  }
  std::sort(names.begin(), names.end());
  return names;
}

Result<std::vector<double>> ReadTimes(const std::string& path) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  std::vector<double> times;
  const auto* d = file.data();
  size_t pos = 0, line_no = 0;
  while (pos < file.size()) {
    size_t end = pos;
    while (end < file.size() && d[end] != '\n') ++end;
    std::string_view line(reinterpret_cast<const char*>(d + pos), end - pos);
    pos = end < file.size() ? end + 1 : end;
    ++line_no;
    const auto toks = internal::SplitWs(line);
    if (toks.empty() || toks[0][0] == '#') continue;
    double t = 0;
    if (toks.size() != 1 || !internal::ParseDouble(toks[0], &t) || !std::isfinite(t))
      return Status::InvalidArgument(path + ":" + std::to_string(line_no) +
                                     ": expected one finite number (seconds)");
    times.push_back(t);
  }
  return times;
}

std::string Rel(const Session& s, const std::string& abs) {
  if (abs.size() > s.path.size() && abs.compare(0, s.path.size(), s.path) == 0 &&
      abs[s.path.size()] == '/')
    return abs.substr(s.path.size() + 1);
  return abs;
}

const char* kMapNames[] = {"map.pcd", "map.ply", "map.las", "map.bin"};

}  // namespace

// ---------------------------------------------------------------- session.json
//
// Read and written with nlohmann-json (ordered, so extra keys keep their file order). The
// parser's exceptions are caught here: nothing escapes core.

namespace {

using OrderedJson = nlohmann::ordered_json;

constexpr size_t kMaxJsonDepth = 64;

// Nesting depth of a JSON text (brackets outside strings), so that hostile input cannot make a
// recursive destructor run deep.
size_t JsonDepth(std::string_view text) {
  size_t depth = 0, max_depth = 0;
  bool in_string = false, escape = false;
  for (char ch : text) {
    if (in_string) {
      if (escape) escape = false;
      else if (ch == '\\') escape = true;
      else if (ch == '"') in_string = false;
    } else if (ch == '"') {
      in_string = true;
    } else if (ch == '{' || ch == '[') {
      max_depth = std::max(max_depth, ++depth);
    } else if ((ch == '}' || ch == ']') && depth > 0) {
      --depth;
    }
  }
  return max_depth;
}

Result<OrderedJson> ParseJsonText(std::string_view text, const std::string& name) {
  if (JsonDepth(text) > kMaxJsonDepth)
    return Status::InvalidArgument(name + ": JSON nested deeper than " +
                                   std::to_string(kMaxJsonDepth) + " levels");
  try {
    return OrderedJson::parse(text.begin(), text.end());
  } catch (const nlohmann::json::parse_error& e) {
    std::string what = e.what();
    const size_t colon = what.find("parse error");
    if (colon != std::string::npos) what = what.substr(colon);
    return Status::InvalidArgument(name + ": byte " + std::to_string(e.byte) + ": " + what);
  } catch (const std::exception& e) {
    return Status::InvalidArgument(name + ": " + e.what());
  }
}

std::string Dump(const OrderedJson& j) {
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

}  // namespace

Result<SessionMeta> ParseSessionJson(const std::string& text, const std::string& name) {
  MAPKEEP_ASSIGN_OR_RETURN(OrderedJson root, ParseJsonText(text, name));
  if (!root.is_object()) return Status::InvalidArgument(name + ": top level is not an object");
  SessionMeta meta;
  OrderedJson extra = OrderedJson::object();
  auto want_string = [&](const OrderedJson& v, const std::string& key, std::string* out) {
    if (!v.is_string())
      return Status::InvalidArgument(name + ": \"" + key + "\" must be a string");
    *out = v.get<std::string>();
    return Status::Ok();
  };
  for (const auto& [key, v] : root.items()) {
    if (key == "format") {
      MAPKEEP_RETURN_IF_ERROR(want_string(v, key, &meta.format));
      if (meta.format.rfind("mapkeep-session/", 0) != 0)
        return Status::InvalidArgument(name + ": format is \"" + meta.format +
                                       "\", expected \"mapkeep-session/1\"");
      if (meta.format != "mapkeep-session/1")
        return Status::Unsupported(name + ": format \"" + meta.format +
                                   "\" is newer than this mapkeep (mapkeep-session/1)");
    } else if (key == "robot") {
      MAPKEEP_RETURN_IF_ERROR(want_string(v, key, &meta.robot));
    } else if (key == "started_at") {
      MAPKEEP_RETURN_IF_ERROR(want_string(v, key, &meta.started_at));
    } else if (key == "initial_guess") {
      if (v.is_null()) continue;
      const bool shaped = v.is_object() && v.contains("T_map_session") &&
                          v["T_map_session"].is_array() && v["T_map_session"].size() == 16;
      if (!shaped)
        return Status::InvalidArgument(
            name + ": initial_guess must be {\"T_map_session\": [16 numbers, row-major]}");
      const OrderedJson& T = v["T_map_session"];
      double m[16];
      for (size_t k = 0; k < 16; ++k) {
        if (!T[k].is_number())
          return Status::InvalidArgument(name + ": initial_guess.T_map_session[" +
                                         std::to_string(k) + "] is not a number");
        m[k] = T[k].get<double>();
      }
      MAPKEEP_ASSIGN_OR_RETURN(Isometry3d iso,
                               FromRowMajor16(m, name + ": initial_guess.T_map_session"));
      meta.initial_guess = iso;
    } else if (key == "sensor") {
      meta.sensor_json = Dump(v);
    } else {
      extra[key] = v;
    }
  }
  if (!extra.empty()) meta.extra_json = Dump(extra);
  return meta;
}

std::string SessionJsonText(const SessionMeta& meta) {
  OrderedJson j = OrderedJson::object();
  j["format"] = meta.format.empty() ? "mapkeep-session/1" : meta.format;
  j["robot"] = meta.robot;
  j["started_at"] = meta.started_at;
  if (meta.initial_guess) {
    const auto m = ToRowMajor16(*meta.initial_guess);
    j["initial_guess"] = {{"T_map_session", std::vector<double>(m.begin(), m.end())}};
  }
  if (!meta.sensor_json.empty()) {
    auto s = ParseJsonText(meta.sensor_json, "sensor_json");
    if (s.ok()) j["sensor"] = std::move(*s);
  }
  if (!meta.extra_json.empty()) {
    auto extra = ParseJsonText(meta.extra_json, "extra_json");
    if (extra.ok() && extra->is_object()) {
      for (const auto& [k, v] : extra->items()) {
        if (k == "format" || k == "robot" || k == "started_at" || k == "initial_guess" ||
            k == "sensor")
          continue;
        j[k] = v;
      }
    }
  }
  return j.dump(2, ' ', false, nlohmann::json::error_handler_t::replace) + "\n";
}

Status WriteSessionJson(const std::string& path, const SessionMeta& meta) {
  if (!meta.sensor_json.empty()) {
    auto s = ParseJsonText(meta.sensor_json, "sensor_json");
    if (!s.ok()) return s.status().WithContext(path);
  }
  if (!meta.extra_json.empty()) {
    auto e = ParseJsonText(meta.extra_json, "extra_json");
    if (!e.ok()) return e.status().WithContext(path);
    if (!e->is_object()) return Status::InvalidArgument(path + ": extra_json is not an object");
  }
  const std::string text = SessionJsonText(meta);
  return WriteFileAtomic(path, text.data(), text.size());
}

// ---------------------------------------------------------------- open

namespace {

// The SC-LIO-SAM / LT-mapper saver layout: Scans/NNNNNN.pcd (sensor frame), optimized_poses.txt
// (KITTI 3x4 per scan, T_world_scan) and times.txt (one absolute time per scan, seconds; made
// relative to the first here and started_at set from it). No session.json.
Result<Session> OpenSaverLayout(const std::string& path) {
  Session s;
  s.path = path;
  s.meta.robot = fs::path(path).filename().string();
  MAPKEEP_ASSIGN_OR_RETURN(auto scans, ListFiles(path + "/Scans", {".pcd", ".bin", ".ply"}));
  if (scans.empty()) return Status::InvalidArgument(path + ": Scans/ holds no .pcd/.bin/.ply");
  MAPKEEP_ASSIGN_OR_RETURN(s.T_session_scan, ReadKittiPoses(path + "/optimized_poses.txt"));
  if (s.T_session_scan.size() != scans.size())
    return Status::InvalidArgument(path + ": optimized_poses.txt has " +
                                   std::to_string(s.T_session_scan.size()) + " poses, Scans/ has " +
                                   std::to_string(scans.size()) + " scans");
  if (IsRegularFile(path + "/times.txt")) {
    MAPKEEP_ASSIGN_OR_RETURN(s.scan_times_s, ReadTimes(path + "/times.txt"));
    if (s.scan_times_s.size() != scans.size())
      return Status::InvalidArgument(path + ": times.txt has " +
                                     std::to_string(s.scan_times_s.size()) + " times, Scans/ has " +
                                     std::to_string(scans.size()) + " scans");
    const double t0 = s.scan_times_s.front();
    for (double& t : s.scan_times_s) t -= t0;
    if (t0 > 1e9) s.meta.started_at = bag::IsoUtc(static_cast<int64_t>(std::llround(t0 * 1e9)));
  }
  for (const auto& n : scans) s.scan_files.push_back(path + "/Scans/" + n);
  s.label_files.assign(scans.size(), "");
  s.score_files.assign(scans.size(), "");
  return s;
}

}  // namespace

Result<Session> OpenSession(const std::string& path_in) {
  std::string path = path_in;
  while (path.size() > 1 && path.back() == '/') path.pop_back();
  Session s;
  s.path = path;
  if (IsRegularFile(path)) {
    const std::string e = Ext(path);
    if (e != ".pcd" && e != ".ply" && e != ".las" && e != ".laz" && e != ".bin")
      return Status::InvalidArgument(path + ": not a session directory or a map file "
                                     "(.pcd .ply .las .bin)");
    s.single_map = true;
    return s;
  }
  if (!IsDirectory(path)) return Status::NotFound(path + ": no such session directory or file");
  const std::string json_path = path + "/session.json";
  if (!IsRegularFile(json_path) && IsDirectory(path + "/Scans") &&
      IsRegularFile(path + "/optimized_poses.txt"))
    return OpenSaverLayout(path);
  if (IsRegularFile(json_path)) {
    MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadFileBytes(json_path, 16u << 20));
    MAPKEEP_ASSIGN_OR_RETURN(s.meta, ParseSessionJson(std::string(bytes.begin(), bytes.end()),
                                                      json_path));
  } else {
    return Status::InvalidArgument(path + ": missing session.json (not a session directory)");
  }
  const std::string scans_dir = path + "/scans";
  if (!IsDirectory(scans_dir)) {
    for (const char* m : kMapNames) {
      if (IsRegularFile(path + "/" + m)) {
        s.single_map = true;
        s.path = path + "/" + m;
        return s;
      }
    }
    return Status::InvalidArgument(path + ": has no scans/ directory and no map file");
  }
  MAPKEEP_ASSIGN_OR_RETURN(auto scans, ListFiles(scans_dir, {".bin", ".pcd", ".ply"}));
  if (scans.empty()) return Status::InvalidArgument(path + ": scans/ holds no .bin/.pcd/.ply");
  for (size_t i = 1; i < scans.size(); ++i)
    if (Stem(scans[i]) == Stem(scans[i - 1]))
      return Status::InvalidArgument(path + ": scans/" + scans[i - 1] + " and scans/" + scans[i] +
                                     " have the same number");
  const std::string poses_path = path + "/poses.txt";
  if (!IsRegularFile(poses_path))
    return Status::InvalidArgument(path + ": missing poses.txt (one pose per scan)");
  MAPKEEP_ASSIGN_OR_RETURN(s.T_session_scan, ReadKittiPoses(poses_path));
  if (s.T_session_scan.size() != scans.size())
    return Status::InvalidArgument(path + ": poses.txt has " +
                                   std::to_string(s.T_session_scan.size()) + " poses, scans/ has " +
                                   std::to_string(scans.size()) + " scans");
  const std::string times_path = path + "/times.txt";
  if (IsRegularFile(times_path)) {
    MAPKEEP_ASSIGN_OR_RETURN(s.scan_times_s, ReadTimes(times_path));
    if (s.scan_times_s.size() != scans.size())
      return Status::InvalidArgument(path + ": times.txt has " +
                                     std::to_string(s.scan_times_s.size()) + " times, scans/ has " +
                                     std::to_string(scans.size()) + " scans");
  }
  for (const auto& n : scans) s.scan_files.push_back(scans_dir + "/" + n);
  s.label_files.assign(scans.size(), "");
  s.score_files.assign(scans.size(), "");
  auto attach = [&](const char* sub, const char* ext, std::vector<std::string>* out) -> Status {
    const std::string d = path + "/" + sub;
    if (!IsDirectory(d)) return Status::Ok();
    MAPKEEP_ASSIGN_OR_RETURN(auto files, ListFiles(d, {ext}));
    for (const auto& f : files) {
      const std::string stem = Stem(f);
      auto it = std::find_if(scans.begin(), scans.end(),
                             [&](const std::string& sc) { return Stem(sc) == stem; });
      if (it == scans.end())
        return Status::InvalidArgument(path + ": " + sub + "/" + f + " has no matching scan in scans/");
      (*out)[static_cast<size_t>(it - scans.begin())] = d + "/" + f;
    }
    return Status::Ok();
  };
  MAPKEEP_RETURN_IF_ERROR(attach("labels", ".label", &s.label_files));
  MAPKEEP_RETURN_IF_ERROR(attach("scores", ".bin", &s.score_files));
  return s;
}

// ---------------------------------------------------------------- load

Result<PointCloud> LoadScan(const Session& s, size_t i, ReadReport* report) {
  ReadReport local;
  ReadReport* rep = report ? report : &local;
  internal::DecodeOptions keep;
  keep.keep_non_finite = true;
  if (s.single_map) {
    if (i != 0) return Status::InvalidArgument(s.path + ": a single-map session has one cloud");
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud map, internal::ReadCloudImpl(s.path, rep, {}));
    return map;
  }
  if (i >= s.num_scans())
    return Status::InvalidArgument(s.path + ": scan " + std::to_string(i) + " of " +
                                   std::to_string(s.num_scans()));
  MAPKEEP_ASSIGN_OR_RETURN(PointCloud cloud, internal::ReadCloudImpl(s.scan_files[i], rep, keep));
  const size_t n = cloud.size();
  if (i < s.label_files.size() && !s.label_files[i].empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(auto labels, ReadLabelFile(s.label_files[i]));
    if (labels.size() != n)
      return Status::InvalidArgument(s.path + ": " + Rel(s, s.label_files[i]) + " has " +
                                     std::to_string(labels.size()) + " labels, " +
                                     Rel(s, s.scan_files[i]) + " has " + std::to_string(n) +
                                     " points");
    cloud.label.resize(n);
    bool any_instance = false;
    for (size_t k = 0; k < n; ++k) {
      cloud.label[k] = static_cast<uint16_t>(labels[k] & 0xFFFFu);
      any_instance |= (labels[k] >> 16) != 0;
    }
    if (any_instance) {
      cloud.instance.resize(n);
      for (size_t k = 0; k < n; ++k) cloud.instance[k] = labels[k] >> 16;
    }
  }
  if (i < s.score_files.size() && !s.score_files[i].empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(s.score_files[i]));
    if (file.size() != 4 * n)
      return Status::InvalidArgument(s.path + ": " + Rel(s, s.score_files[i]) + " has " +
                                     std::to_string(file.size()) + " bytes, expected " +
                                     std::to_string(4 * n) + " (float32 per point of " +
                                     Rel(s, s.scan_files[i]) + ")");
    cloud.confidence.resize(n);
    if (n) std::memcpy(cloud.confidence.data(), file.data(), 4 * n);
    for (float& c : cloud.confidence) c = std::isfinite(c) ? std::clamp(c, 0.0f, 1.0f) : 0.0f;
  }
  if (!s.scan_times_s.empty()) cloud.timestamp.assign(n, s.scan_times_s[i]);
  cloud.scan_index.assign(n, static_cast<uint32_t>(i));
  rep->dropped_non_finite = cloud.RemoveNonFinite();
  return cloud;
}

Result<PointCloud> AccumulateSession(const Session& s, const AccumulateOptions& o,
                                     ReadReport* report) {
  ReadReport total;
  PointCloud out;
  if (s.single_map) {
    MAPKEEP_ASSIGN_OR_RETURN(out, LoadScan(s, 0, &total));
    out.scan_index.assign(out.size(), 0);
  } else {
    const float min2 = o.min_range_m * o.min_range_m;
    const float max2 = o.max_range_m * o.max_range_m;
    for (size_t i = 0; i < s.num_scans(); ++i) {
      ReadReport rep;
      MAPKEEP_ASSIGN_OR_RETURN(PointCloud scan, LoadScan(s, i, &rep));
      total.points_in_file += rep.points_in_file;
      total.dropped_non_finite += rep.dropped_non_finite;
      if (i == 0) {
        total.fields_in_file = rep.fields_in_file;
        total.skipped_fields = rep.skipped_fields;
      }
      for (auto& w : rep.warnings) total.warnings.push_back(Rel(s, s.scan_files[i]) + ": " + w);
      if (o.min_range_m > 0 || o.max_range_m > 0) {
        std::vector<uint8_t> keep(scan.size());
        for (size_t k = 0; k < scan.size(); ++k) {
          const float r2 = scan.points[k].squaredNorm();
          keep[k] = r2 >= min2 && (o.max_range_m <= 0 || r2 <= max2);
        }
        scan = scan.Filter(keep);
      }
      TransformInPlace(scan, s.T_session_scan[i]);
      if (out.empty() && i == 0) {
        out = std::move(scan);
      } else {
        out.Append(scan);
      }
    }
  }
  if (o.voxel_size_m > 0) out = VoxelDownsample(out, o.voxel_size_m);
  if (report) *report = std::move(total);
  return out;
}

Result<SessionSummary> SummarizeSession(const Session& s) {
  SessionSummary sum;
  auto count_classes = [&](const PointCloud& c) {
    for (uint16_t l : c.label) ++sum.class_counts[l];
  };
  if (s.single_map) {
    ReadReport rep;
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud map, LoadScan(s, 0, &rep));
    sum.num_scans = 1;
    sum.total_points = map.size();
    sum.dropped_non_finite = rep.dropped_non_finite;
    sum.fields = map.fields();
    sum.has_labels = map.has_label();
    sum.has_scores = map.has_confidence();
    if (!map.empty()) sum.bounds_session = map.Bounds().cast<double>();
    count_classes(map);
    return sum;
  }
  sum.num_scans = s.num_scans();
  sum.has_times = !s.scan_times_s.empty();
  if (sum.has_times) {
    const auto [mn, mx] = std::minmax_element(s.scan_times_s.begin(), s.scan_times_s.end());
    sum.duration_s = *mx - *mn;
  }
  for (size_t i = 0; i < s.num_scans(); ++i) {
    sum.has_labels |= !s.label_files[i].empty();
    sum.has_scores |= !s.score_files[i].empty();
    ReadReport rep;
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud scan, LoadScan(s, i, &rep));
    sum.total_points += scan.size();
    sum.dropped_non_finite += rep.dropped_non_finite;
    sum.fields |= scan.fields();
    count_classes(scan);
    if (scan.empty()) continue;
    const Eigen::AlignedBox3d b = scan.Bounds().cast<double>();
    for (int c = 0; c < 8; ++c)
      sum.bounds_session.extend(s.T_session_scan[i] *
                                b.corner(static_cast<Eigen::AlignedBox3d::CornerType>(c)));
  }
  return sum;
}

// ---------------------------------------------------------------- write

Status WriteSession(const std::string& dir, const SessionMeta& meta,
                    const std::vector<PointCloud>& scans, const std::vector<Isometry3d>& poses,
                    const std::vector<double>& times_s) {
  if (poses.size() != scans.size())
    return Status::InvalidArgument(dir + ": " + std::to_string(scans.size()) + " scans but " +
                                   std::to_string(poses.size()) + " poses");
  if (!times_s.empty() && times_s.size() != scans.size())
    return Status::InvalidArgument(dir + ": " + std::to_string(scans.size()) + " scans but " +
                                   std::to_string(times_s.size()) + " times");
  bool any_label = false, any_score = false;
  for (const auto& sc : scans) {
    const std::string problem = sc.Validate();
    if (!problem.empty()) return Status::InvalidArgument(dir + ": inconsistent scan: " + problem);
    any_label |= sc.has_label();
    any_score |= sc.has_confidence();
  }
  std::error_code ec;
  fs::create_directories(dir + "/scans", ec);
  if (ec) return Status::IoError(dir + ": cannot create scans/: " + ec.message());
  if (any_label) fs::create_directories(dir + "/labels", ec);
  if (any_score) fs::create_directories(dir + "/scores", ec);
  if (ec) return Status::IoError(dir + ": cannot create labels/ or scores/: " + ec.message());
  for (size_t i = 0; i < scans.size(); ++i) {
    char stem[32];
    std::snprintf(stem, sizeof(stem), "%06zu", i);
    const PointCloud& sc = scans[i];
    MAPKEEP_RETURN_IF_ERROR(WriteKittiBin(dir + "/scans/" + stem + ".bin", sc));
    if (sc.has_label()) {
      std::vector<uint32_t> labels(sc.size());
      for (size_t k = 0; k < sc.size(); ++k)
        labels[k] = sc.label[k] | (sc.has_instance() ? (sc.instance[k] << 16) : 0u);
      MAPKEEP_RETURN_IF_ERROR(WriteLabelFile(dir + "/labels/" + stem + ".label", labels));
    }
    if (sc.has_confidence())
      MAPKEEP_RETURN_IF_ERROR(WriteFileAtomic(dir + "/scores/" + stem + ".bin",
                                              sc.confidence.data(), 4 * sc.size()));
  }
  MAPKEEP_RETURN_IF_ERROR(WriteKittiPoses(dir + "/poses.txt", poses));
  if (!times_s.empty()) {
    std::string text;
    char buf[40];
    for (double t : times_s) {
      std::snprintf(buf, sizeof(buf), "%.17g\n", t);
      text += buf;
    }
    MAPKEEP_RETURN_IF_ERROR(WriteFileAtomic(dir + "/times.txt", text.data(), text.size()));
  }
  return WriteSessionJson(dir + "/session.json", meta);
}

}  // namespace mapkeep::io
