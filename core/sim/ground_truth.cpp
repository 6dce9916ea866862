// Ground truth: the epoch's static surface with observability, removed/added surfaces, the
// objects list, and writing a simulated session directory with gt/.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/common/kdtree.h"
#include "core/common/semantic.h"
#include "core/sim/sim_internal.h"
#include "core/sim/simulator.h"
#ifdef MAPKEEP_SIM_USE_IO_SESSION
#include "core/io/session.h"
#endif

namespace mapkeep::sim {

namespace fs = std::filesystem;
using internal::SceneAccess;
using internal::WorldPrim;

namespace {

void ComputeObservability(const World& world, int epoch, const SurfaceParams& params,
                          const std::vector<const SimSession*>& sessions,
                          const std::vector<Eigen::Vector3d>& samples, std::vector<uint8_t>& obs) {
  obs.assign(samples.size(), 0);
  struct Pos {
    Eigen::Vector3d p;
    double min_r, max_r, tan_up, tan_down;
  };
  std::vector<Pos> all;
  for (const SimSession* s : sessions) {
    if (!s) continue;
    const auto ps = s->SensorPositionsMap();
    for (const auto& p : ps)
      all.push_back({p, s->lidar.min_range_m, s->lidar.max_range_m,
                     std::tan(s->lidar.FovUpDeg() * M_PI / 180.0),
                     std::tan(s->lidar.FovDownDeg() * M_PI / 180.0)});
  }
  if (all.empty()) return;
  std::vector<Pos> pos;
  const size_t m = std::max(1, params.max_positions);
  if (all.size() <= m) {
    pos = all;
  } else {
    for (size_t k = 0; k < m; ++k) pos.push_back(all[k * (all.size() - 1) / (m - 1 > 0 ? m - 1 : 1)]);
  }
  const EpochScene scene(world, epoch);
  const std::vector<WorldPrim> none;
  ParallelFor(
      samples.size(),
      [&](size_t b, size_t e) {
        for (size_t i = b; i < e; ++i) {
          const Eigen::Vector3d& x = samples[i];
          for (const Pos& q : pos) {
            const Eigen::Vector3d v = x - q.p;
            const double d = v.norm();
            if (d < q.min_r || d > q.max_r) continue;
            const double horiz = std::hypot(v.x(), v.y());
            if (v.z() > q.tan_up * horiz || v.z() < q.tan_down * horiz) continue;
            const double reach = d - params.los_tolerance_m;
            if (reach <= 0) {
              obs[i] = 1;
              break;
            }
            const auto hit = SceneAccess::Cast(scene, q.p, v / d, reach, none);
            if (!hit) {
              obs[i] = 1;
              break;
            }
          }
        }
      },
      params.num_threads);
}

}  // namespace

SurfaceSamples StaticSurface(const World& world, int epoch, const SurfaceParams& params,
                             const std::vector<const SimSession*>& sessions) {
  SurfaceSamples out;
  if (epoch < 0 || epoch >= world.num_epochs || params.spacing_m <= 0.0) return out;
  const double s = params.spacing_m;
  const EpochScene statics(world, epoch, /*static_state_only=*/true);
  const auto& prims = SceneAccess::Prims(statics);
  std::vector<Eigen::Vector3d> pts;
  std::vector<uint16_t> labels;
  std::vector<uint32_t> inst;
  // Objects: every primitive's faces, minus what is inside another solid or under the ground.
  std::vector<Eigen::Vector3d> buf;
  for (size_t k = 0; k < prims.size(); ++k) {
    buf.clear();
    internal::SamplePrimSurface(prims[k], s, buf);
    for (const auto& p : buf) {
      if (p.z() < world.GroundHeight(p.x(), p.y()) - 1e-3) continue;
      if (SceneAccess::Inside(statics, p, static_cast<int>(k), 1e-3)) continue;
      pts.push_back(p);
      labels.push_back(prims[k].semantic_class);
      inst.push_back(prims[k].instance);
    }
  }
  // Ground: a grid over the heightfield, minus what is inside a static solid.
  const Heightfield& g = world.ground;
  const double x0 = g.origin_m.x(), y0 = g.origin_m.y();
  const double x1 = x0 + (g.nx - 1) * g.cell_m, y1 = y0 + (g.ny - 1) * g.cell_m;
  const int nx = static_cast<int>(std::floor((x1 - x0) / s)), ny = static_cast<int>(std::floor((y1 - y0) / s));
  for (int iy = 0; iy < ny; ++iy)
    for (int ix = 0; ix < nx; ++ix) {
      const double x = x0 + (ix + 0.5) * s, y = y0 + (iy + 0.5) * s;
      const Eigen::Vector3d p(x, y, world.GroundHeight(x, y));
      if (SceneAccess::Inside(statics, p, -1, 1e-3)) continue;
      pts.push_back(p);
      labels.push_back(world.GroundClass(x, y));
      inst.push_back(0);
    }
  out.cloud.Resize(0);
  out.cloud.points.reserve(pts.size());
  for (const auto& p : pts) out.cloud.points.push_back(p.cast<float>());
  out.cloud.label = std::move(labels);
  out.cloud.instance = std::move(inst);
  ComputeObservability(world, epoch, params, sessions, pts, out.observable);
  return out;
}

SurfaceChange ChangedSurface(const World& world, int epoch_before, int epoch_after,
                             const SurfaceParams& params, double tolerance_m) {
  SurfaceChange out;
  const double tol = tolerance_m > 0.0 ? tolerance_m : 2.0 * params.spacing_m;
  SurfaceParams p = params;
  const SurfaceSamples a = StaticSurface(world, epoch_before, p);
  const SurfaceSamples b = StaticSurface(world, epoch_after, p);
  if (a.cloud.empty() || b.cloud.empty()) return out;
  const KdTree3f ta(a.cloud.points), tb(b.cloud.points);
  const auto da = NearestDistances(a.cloud.points, tb, static_cast<float>(4 * tol), params.num_threads);
  const auto db = NearestDistances(b.cloud.points, ta, static_cast<float>(4 * tol), params.num_threads);
  std::vector<uint8_t> ka(da.size()), kb(db.size());
  for (size_t i = 0; i < da.size(); ++i) ka[i] = da[i] > tol;
  for (size_t i = 0; i < db.size(); ++i) kb[i] = db[i] > tol;
  out.removed = a.cloud.Filter(ka);
  out.added = b.cloud.Filter(kb);
  return out;
}

// ---------------------------------------------------------------------------------------------
// objects.json (hand-written: core uses no json library)

namespace {

std::string JsonString(const std::string& s) {
  std::string o = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') o += '\\', o += c;
    else if (static_cast<unsigned char>(c) < 0x20) {
      char b[8];
      std::snprintf(b, sizeof b, "\\u%04x", c);
      o += b;
    } else {
      o += c;
    }
  }
  return o + "\"";
}

std::string Num(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.9g", v);
  return b;
}

}  // namespace

std::string ObjectsJson(const World& world) {
  std::ostringstream j;
  j << "{\n  \"format\": \"mapkeep-sim-objects/1\",\n";
  j << "  \"preset\": " << JsonString(SitePresetName(world.params.preset)) << ",\n";
  j << "  \"seed\": " << world.params.seed << ",\n";
  j << "  \"num_epochs\": " << world.num_epochs << ",\n";
  j << "  \"days_between_epochs\": " << Num(world.params.days_between_epochs) << ",\n";
  j << "  \"extent_m\": [" << Num(world.extent_m.min().x()) << ", " << Num(world.extent_m.min().y())
    << ", " << Num(world.extent_m.max().x()) << ", " << Num(world.extent_m.max().y()) << "],\n";
  j << "  \"objects\": [";
  for (size_t k = 0; k < world.objects.size(); ++k) {
    const Object& o = world.objects[k];
    j << (k ? ",\n" : "\n") << "    {\"id\": " << o.id << ", \"kind\": " << JsonString(ObjectKindName(o.kind))
      << ", \"class\": " << o.semantic_class
      << ", \"class_name\": " << JsonString(semantic::ClassName(o.semantic_class)) << ", \"exists\": [";
    for (int e = 0; e < world.num_epochs; ++e) j << (e ? ", " : "") << int(o.exists[e]);
    j << "], \"state\": [";
    for (int e = 0; e < world.num_epochs; ++e)
      j << (e ? ", " : "") << JsonString(o.ExistsIn(e) ? StateName(o.state[e]) : "absent");
    j << "], \"poses\": [";
    for (int e = 0; e < world.num_epochs; ++e) {
      const auto m = ToRowMajor16(o.T_map_object[e]);
      j << (e ? ", " : "") << "[";
      for (int i = 0; i < 16; ++i) j << (i ? ", " : "") << Num(m[i]);
      j << "]";
    }
    j << "], \"size_m\": [" << Num(o.size_m.x()) << ", " << Num(o.size_m.y()) << ", " << Num(o.size_m.z())
      << "], \"speed_mps\": " << Num(o.speed_mps) << ", \"path_length_m\": " << Num(o.path_length_m)
      << ", \"note\": " << JsonString(o.note) << "}";
  }
  j << "\n  ],\n  \"changes\": [";
  for (size_t k = 0; k < world.changes.size(); ++k) {
    const EpochChange& c = world.changes[k];
    j << (k ? ",\n" : "\n") << "    {\"epoch\": " << c.epoch << ", \"object_id\": " << c.object_id
      << ", \"what\": " << JsonString(c.what) << "}";
  }
  j << "\n  ]\n}\n";
  return j.str();
}

// ---------------------------------------------------------------------------------------------
// Writing

namespace {

Status WriteBytes(const fs::path& path, const void* data, size_t size) {
  std::error_code ec;
  fs::create_directories(path.parent_path(), ec);
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  if (!f) return Status::IoError(path.string() + ": cannot open for writing");
  f.write(static_cast<const char*>(data), static_cast<std::streamsize>(size));
  f.close();
  if (!f) return Status::IoError(path.string() + ": write failed");
  return Status::Ok();
}
Status WriteText(const fs::path& path, const std::string& text) {
  return WriteBytes(path, text.data(), text.size());
}

std::string ScanName(size_t i, const char* ext) {
  char b[32];
  std::snprintf(b, sizeof b, "%06zu%s", i, ext);
  return b;
}

std::string KittiLine(const Isometry3d& T) {
  const auto m = ToRowMajor12(T);
  std::string s;
  for (int i = 0; i < 12; ++i) {
    char b[32];
    std::snprintf(b, sizeof b, "%s%.9g", i ? " " : "", m[i]);
    s += b;
  }
  return s + "\n";
}

/// Binary little-endian PLY: x y z float, label ushort, instance uint, [observable uchar].
Status WriteGtPly(const fs::path& path, const PointCloud& c, const std::vector<uint8_t>* obs) {
  std::string h = "ply\nformat binary_little_endian 1.0\ncomment mapkeep simulator ground truth\n";
  h += "element vertex " + std::to_string(c.size()) + "\n";
  h += "property float x\nproperty float y\nproperty float z\nproperty ushort label\n"
       "property uint instance\n";
  if (obs) h += "property uchar observable\n";
  h += "end_header\n";
  const size_t rec = 12 + 2 + 4 + (obs ? 1 : 0);
  std::vector<char> buf(h.size() + rec * c.size());
  std::memcpy(buf.data(), h.data(), h.size());
  char* p = buf.data() + h.size();
  for (size_t i = 0; i < c.size(); ++i) {
    std::memcpy(p, c.points[i].data(), 12);
    const uint16_t l = c.label.empty() ? 0 : c.label[i];
    const uint32_t in = c.instance.empty() ? 0 : c.instance[i];
    std::memcpy(p + 12, &l, 2);
    std::memcpy(p + 14, &in, 4);
    if (obs) p[18] = static_cast<char>((*obs)[i]);
    p += rec;
  }
  return WriteBytes(path, buf.data(), buf.size());
}

[[maybe_unused]] std::string Matrix16Json(const Isometry3d& T) {
  const auto m = ToRowMajor16(T);
  std::string s = "[";
  for (int i = 0; i < 16; ++i) s += (i ? ", " : "") + Num(m[i]);
  return s + "]";
}

std::string SensorJson(const LidarParams& l) {
  return "{\"type\": \"simulated-lidar\", \"beams\": " + std::to_string(l.beams) +
         ", \"fov_up_deg\": " + Num(l.FovUpDeg()) + ", \"fov_down_deg\": " + Num(l.FovDownDeg()) +
         ", \"azimuth_resolution_deg\": " + Num(l.azimuth_resolution_deg) +
         ", \"max_range_m\": " + Num(l.max_range_m) + ", \"range_noise_sigma_m\": " +
         Num(l.range_noise_sigma_m) + "}";
}

#ifndef MAPKEEP_SIM_USE_IO_SESSION
// Fallback writer of the session directory format (used until core/io's WriteSession exists).
Status WriteSessionDir(const fs::path& dir, const SimSession& s) {
  std::string j = "{\n  \"format\": \"mapkeep-session/1\",\n  \"robot\": " + JsonString(s.robot) +
                  ",\n  \"started_at\": " + JsonString(s.started_at);
  if (s.initial_guess) j += ",\n  \"initial_guess\": {\"T_map_session\": " + Matrix16Json(*s.initial_guess) + "}";
  j += ",\n  \"sensor\": " + SensorJson(s.lidar) + "\n}\n";
  MAPKEEP_RETURN_IF_ERROR(WriteText(dir / "session.json", j));
  std::string poses, times;
  for (size_t i = 0; i < s.scans.size(); ++i) {
    poses += KittiLine(s.T_session_scan[i]);
    times += Num(s.times_s[i]) + "\n";
    const PointCloud& c = s.scans[i];
    std::vector<float> xyzi(c.size() * 4);
    std::vector<uint32_t> lab(c.size());
    for (size_t k = 0; k < c.size(); ++k) {
      xyzi[4 * k] = c.points[k].x();
      xyzi[4 * k + 1] = c.points[k].y();
      xyzi[4 * k + 2] = c.points[k].z();
      xyzi[4 * k + 3] = c.intensity[k];
      lab[k] = c.label[k];
    }
    MAPKEEP_RETURN_IF_ERROR(WriteBytes(dir / "scans" / ScanName(i, ".bin"), xyzi.data(), xyzi.size() * 4));
    MAPKEEP_RETURN_IF_ERROR(WriteBytes(dir / "labels" / ScanName(i, ".label"), lab.data(), lab.size() * 4));
    MAPKEEP_RETURN_IF_ERROR(WriteBytes(dir / "scores" / ScanName(i, ".bin"), c.confidence.data(), c.size() * 4));
  }
  MAPKEEP_RETURN_IF_ERROR(WriteText(dir / "poses.txt", poses));
  return WriteText(dir / "times.txt", times);
}
#endif

}  // namespace

Status WriteSimulatedSession(const std::string& dir_str, const World& world,
                             const SimSession& session, const WriteParams& params) {
  const fs::path dir(dir_str);
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return Status::IoError(dir_str + ": cannot create directory: " + ec.message());
#ifdef MAPKEEP_SIM_USE_IO_SESSION
  {
    io::SessionMeta meta;
    meta.robot = session.robot;
    meta.started_at = session.started_at;
    meta.initial_guess = session.initial_guess;
    meta.sensor_json = SensorJson(session.lidar);
    MAPKEEP_RETURN_IF_ERROR(io::WriteSession(dir_str, meta, session.scans, session.T_session_scan,
                                             session.times_s));
  }
#else
  MAPKEEP_RETURN_IF_ERROR(WriteSessionDir(dir, session));
#endif
  const fs::path gt = dir / "gt";
  for (size_t i = 0; i < session.scans.size(); ++i) {
    const auto& st = session.states[i];
    MAPKEEP_RETURN_IF_ERROR(WriteBytes(gt / "states" / ScanName(i, ".bin"), st.data(), st.size()));
    const auto& in = session.scans[i].instance;
    MAPKEEP_RETURN_IF_ERROR(WriteBytes(gt / "instances" / ScanName(i, ".bin"), in.data(), in.size() * 4));
    std::vector<uint32_t> tl(session.true_labels[i].begin(), session.true_labels[i].end());
    MAPKEEP_RETURN_IF_ERROR(WriteBytes(gt / "labels" / ScanName(i, ".label"), tl.data(), tl.size() * 4));
  }
  MAPKEEP_RETURN_IF_ERROR(WriteText(gt / "T_map_session.txt", KittiLine(session.T_map_session)));
  std::string poses;
  for (const auto& T : session.T_session_scan_true) poses += KittiLine(T);
  MAPKEEP_RETURN_IF_ERROR(WriteText(gt / "poses_true.txt", poses));
  MAPKEEP_RETURN_IF_ERROR(WriteText(gt / "objects.json", ObjectsJson(world)));
  if (params.write_static_map) {
    const SurfaceSamples ss = StaticSurface(world, session.epoch, params.surface, {&session});
    MAPKEEP_RETURN_IF_ERROR(WriteGtPly(gt / "static_map.ply", ss.cloud, &ss.observable));
  }
  if (params.write_changed_surfaces && session.epoch > 0) {
    const SurfaceChange ch = ChangedSurface(world, session.epoch - 1, session.epoch, params.surface);
    MAPKEEP_RETURN_IF_ERROR(WriteGtPly(gt / "removed_surface.ply", ch.removed, nullptr));
    MAPKEEP_RETURN_IF_ERROR(WriteGtPly(gt / "added_surface.ply", ch.added, nullptr));
  }
  return Status::Ok();
}

}  // namespace mapkeep::sim
