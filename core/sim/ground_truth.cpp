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
#include "core/io/session.h"

namespace mapkeep::sim {

namespace fs = std::filesystem;
using internal::SceneAccess;
using internal::WorldPrim;

namespace {

// obs: 1 = some position sees the sample; with `exposed_by` (sorted object ids), 2 = no position
// sees it but one's line to it first meets one of those objects.
void ComputeObservability(const World& world, int epoch, const SurfaceParams& params,
                          const std::vector<const SimSession*>& sessions,
                          const std::vector<Eigen::Vector3d>& samples, std::vector<uint8_t>& obs,
                          const std::vector<uint32_t>* exposed_by = nullptr) {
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
        std::vector<std::pair<double, uint32_t>> order(pos.size());
        for (size_t i = b; i < e; ++i) {
          const Eigen::Vector3d& x = samples[i];
          // Nearest positions first: they are the likeliest to see the sample.
          for (size_t k = 0; k < pos.size(); ++k)
            order[k] = {(x - pos[k].p).squaredNorm(), static_cast<uint32_t>(k)};
          std::sort(order.begin(), order.end());
          for (const auto& [d2, k] : order) {
            const Pos& q = pos[k];
            if (d2 > q.max_r * q.max_r) break;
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
            if (exposed_by && std::binary_search(exposed_by->begin(), exposed_by->end(), hit->instance))
              obs[i] = 2;
          }
        }
      },
      params.num_threads);
}

}  // namespace

namespace {

// Samples of the static surface of `epoch`; when `regions` is non-null only primitives whose
// footprint meets a region and ground samples inside a region (the same samples as without
// regions: the grid is global).
SurfaceSamples SampleStatic(const World& world, int epoch, const SurfaceParams& params,
                            const std::vector<Eigen::AlignedBox2d>* regions) {
  SurfaceSamples out;
  if (epoch < 0 || epoch >= world.num_epochs || params.spacing_m <= 0.0) return out;
  const double s = params.spacing_m;
  const EpochScene statics(world, epoch, /*static_state_only=*/true);
  const auto& prims = SceneAccess::Prims(statics);
  auto in_regions = [&](const Eigen::AlignedBox2d& b) {
    if (!regions) return true;
    for (const auto& r : *regions)
      if (r.intersects(b)) return true;
    return false;
  };
  // Work items: one per primitive, then one per ground row; results concatenated in order.
  const Heightfield& g = world.ground;
  const double x0 = g.origin_m.x(), y0 = g.origin_m.y();
  const double x1 = x0 + (g.nx - 1) * g.cell_m, y1 = y0 + (g.ny - 1) * g.cell_m;
  const int nx = std::max(0, static_cast<int>(std::floor((x1 - x0) / s)));
  const int ny = std::max(0, static_cast<int>(std::floor((y1 - y0) / s)));
  struct Chunk {
    std::vector<Eigen::Vector3f> pts;
    std::vector<uint16_t> labels;
    std::vector<uint32_t> inst;
  };
  std::vector<Chunk> chunks(prims.size() + static_cast<size_t>(ny));
  const size_t num_items = chunks.size();
  // ParallelFor gives one thread per 1024 items; split finer by hand.
  const size_t num_blocks = std::min<size_t>(num_items, 4096);
  std::vector<size_t> block_begin(num_blocks + 1);
  for (size_t b = 0; b <= num_blocks; ++b) block_begin[b] = b * num_items / std::max<size_t>(1, num_blocks);
  auto work = [&](size_t item) {
    Chunk& c = chunks[item];
    if (item < prims.size()) {
      const auto& pr = prims[item];
      if (!in_regions(Eigen::AlignedBox2d(pr.aabb_min.head<2>(), pr.aabb_max.head<2>()))) return;
      std::vector<Eigen::Vector3d> buf;
      internal::SamplePrimSurface(pr, s, buf);
      for (const auto& p : buf) {
        if (p.z() < world.GroundHeight(p.x(), p.y()) - 1e-3) continue;
        if (SceneAccess::Inside(statics, p, static_cast<int>(item), 1e-3)) continue;
        c.pts.push_back(p.cast<float>());
        c.labels.push_back(pr.semantic_class);
        c.inst.push_back(pr.instance);
      }
      return;
    }
    const int iy = static_cast<int>(item - prims.size());
    const double y = y0 + (iy + 0.5) * s;
    int ix0 = 0, ix1 = nx;  // whole row, or the parts inside regions
    std::vector<std::pair<int, int>> spans;
    if (regions) {
      for (const auto& r : *regions) {
        if (y < r.min().y() || y > r.max().y()) continue;
        const int a = std::max(0, static_cast<int>(std::floor((r.min().x() - x0) / s)));
        const int b = std::min(nx, static_cast<int>(std::ceil((r.max().x() - x0) / s)));
        if (a < b) spans.emplace_back(a, b);
      }
      std::sort(spans.begin(), spans.end());
    } else {
      spans.emplace_back(ix0, ix1);
    }
    int done = 0;  // merge overlapping spans so that no sample is emitted twice
    for (auto [a, b] : spans) {
      a = std::max(a, done);
      for (int ix = a; ix < b; ++ix) {
        const double x = x0 + (ix + 0.5) * s;
        const Eigen::Vector3d p(x, y, world.GroundHeight(x, y));
        if (SceneAccess::Inside(statics, p, -1, 1e-3)) continue;
        c.pts.push_back(p.cast<float>());
        c.labels.push_back(world.GroundClass(x, y));
        c.inst.push_back(0);
      }
      done = std::max(done, b);
    }
  };
  ParallelFor(
      num_blocks * 1024,
      [&](size_t b, size_t e) {
        // Block blk is owned by the range holding index blk * 1024.
        for (size_t blk = (b + 1023) / 1024; blk * 1024 < e && blk < num_blocks; ++blk)
          for (size_t it = block_begin[blk]; it < block_begin[blk + 1]; ++it) work(it);
      },
      params.num_threads);
  size_t n = 0;
  for (const auto& c : chunks) n += c.pts.size();
  out.cloud.points.reserve(n);
  out.cloud.label.reserve(n);
  out.cloud.instance.reserve(n);
  for (auto& c : chunks) {
    out.cloud.points.insert(out.cloud.points.end(), c.pts.begin(), c.pts.end());
    out.cloud.label.insert(out.cloud.label.end(), c.labels.begin(), c.labels.end());
    out.cloud.instance.insert(out.cloud.instance.end(), c.inst.begin(), c.inst.end());
  }
  return out;
}

}  // namespace

SurfaceSamples StaticSurface(const World& world, int epoch, const SurfaceParams& params,
                             const std::vector<const SimSession*>& sessions) {
  SurfaceSamples out = SampleStatic(world, epoch, params, nullptr);
  std::vector<Eigen::Vector3d> pts(out.cloud.size());
  for (size_t i = 0; i < pts.size(); ++i) pts[i] = out.cloud.points[i].cast<double>();
  ComputeObservability(world, epoch, params, sessions, pts, out.observable);
  return out;
}

std::vector<uint8_t> VisibleFrom(const World& world, int epoch, const std::vector<Eigen::Vector3f>& points,
                                 const SurfaceParams& params, const std::vector<const SimSession*>& sessions,
                                 std::vector<uint32_t> exposed_by) {
  std::vector<Eigen::Vector3d> samples(points.size());
  for (size_t i = 0; i < points.size(); ++i) samples[i] = points[i].cast<double>();
  std::sort(exposed_by.begin(), exposed_by.end());
  std::vector<uint8_t> obs;
  ComputeObservability(world, epoch, params, sessions, samples, obs, exposed_by.empty() ? nullptr : &exposed_by);
  return obs;
}

SurfaceChange ChangedSurface(const World& world, int epoch_before, int epoch_after,
                             const SurfaceParams& params, double tolerance_m) {
  SurfaceChange out;
  if (epoch_before < 0 || epoch_after < 0 || epoch_before >= world.num_epochs ||
      epoch_after >= world.num_epochs)
    return out;
  const double tol = tolerance_m > 0.0 ? tolerance_m : 2.0 * params.spacing_m;
  // Only where the static scene differs can the surface differ: the footprints (plus a margin)
  // of objects static in one epoch and not (or elsewhere) in the other. Sampling is
  // deterministic, so everywhere else the two epochs give identical samples.
  std::vector<Eigen::AlignedBox2d> regions;
  const double margin = 1.0 + tol;
  for (const Object& o : world.objects) {
    const bool a = o.ExistsIn(epoch_before) && o.state[epoch_before] == State::kStatic;
    const bool b = o.ExistsIn(epoch_after) && o.state[epoch_after] == State::kStatic;
    if (!a && !b) continue;
    if (a && b && o.T_map_object[epoch_before].isApprox(o.T_map_object[epoch_after], 1e-12)) continue;
    std::vector<WorldPrim> prims;
    if (a) internal::AppendPrims(o, o.T_map_object[epoch_before], prims);
    if (b) internal::AppendPrims(o, o.T_map_object[epoch_after], prims);
    for (const auto& p : prims)
      regions.emplace_back(p.aabb_min.head<2>() - Eigen::Vector2d::Constant(margin),
                           p.aabb_max.head<2>() + Eigen::Vector2d::Constant(margin));
  }
  if (regions.empty()) return out;
  const SurfaceSamples a = SampleStatic(world, epoch_before, params, &regions);
  const SurfaceSamples b = SampleStatic(world, epoch_after, params, &regions);
  auto diff = [&](const PointCloud& from, const PointCloud& to) {
    if (to.empty()) return from;
    const KdTree3f tree(to.points);
    const auto d = NearestDistances(from.points, tree, static_cast<float>(4 * tol), params.num_threads);
    std::vector<uint8_t> keep(d.size());
    for (size_t i = 0; i < d.size(); ++i) keep[i] = d[i] > tol;
    return from.Filter(keep);
  };
  out.removed = diff(a.cloud, b.cloud);
  out.added = diff(b.cloud, a.cloud);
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

std::string SensorJson(const LidarParams& l) {
  return "{\"type\": \"simulated-lidar\", \"beams\": " + std::to_string(l.beams) +
         ", \"fov_up_deg\": " + Num(l.FovUpDeg()) + ", \"fov_down_deg\": " + Num(l.FovDownDeg()) +
         ", \"azimuth_resolution_deg\": " + Num(l.azimuth_resolution_deg) +
         ", \"max_range_m\": " + Num(l.max_range_m) + ", \"range_noise_sigma_m\": " +
         Num(l.range_noise_sigma_m) + "}";
}


}  // namespace

Status WriteSimulatedSession(const std::string& dir_str, const World& world,
                             const SimSession& session, const WriteParams& params) {
  const fs::path dir(dir_str);
  if (params.write_static_map || params.write_changed_surfaces) {
    const double area = world.extent_m.volume();
    const double s = params.surface.spacing_m;
    if (!(s > 0.0) || area / (s * s) > 2e8)
      return Status::InvalidArgument(
          "surface spacing " + std::to_string(s) + " m would sample the " +
          std::to_string(static_cast<int>(std::sqrt(area))) +
          " m site into more than 200 M ground points: use a larger spacing");
  }
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return Status::IoError(dir_str + ": cannot create directory: " + ec.message());
  {
    io::SessionMeta meta;
    meta.robot = session.robot;
    meta.started_at = session.started_at;
    meta.initial_guess = session.initial_guess;
    meta.sensor_json = SensorJson(session.lidar);
    // What a robot uploads: no true instance ids (a segmentation network gives none); they go
    // to gt/instances.
    std::vector<PointCloud> scans = session.scans;
    for (PointCloud& c : scans) c.RemoveFields(static_cast<FieldMask>(Field::kInstance));
    MAPKEEP_RETURN_IF_ERROR(
        io::WriteSession(dir_str, meta, scans, session.T_session_scan, session.times_s));
  }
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
