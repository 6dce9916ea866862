#include "core/pipeline/region.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <string>
#include <utility>

#include "core/common/bytes.h"

namespace mapkeep::pipeline {
namespace {

// ---- the serialised PersistenceHistory (core/persistence/history.h documents the layout) ----
constexpr char kMagic[4] = {'M', 'K', 'P', 'H'};
constexpr uint32_t kFormatVersion = 1;
constexpr size_t kHeaderBytes = 4 + 4 + 4 + 8;
constexpr size_t kEntryFixedBytes = 8 + 12 + 2 + 1 + 1 + 2;  // time, xyz, class, present, reserved, num_shape

struct CellSpan {
  int32_t cx = 0, cy = 0;
  uint32_t entries = 0;
  size_t begin = 0, end = 0;  // byte range of the entries
};

struct ParsedHistory {
  float cell_m = 0;
  std::vector<CellSpan> cells;
};

// Offset after `count` entries starting at `at` (no further than `limit`); npos when truncated.
size_t SkipEntries(const uint8_t* d, size_t at, size_t limit, uint32_t count) {
  for (uint32_t i = 0; i < count; ++i) {
    if (limit - at < kEntryFixedBytes) return std::string::npos;
    const uint16_t ns = LoadBytes<uint16_t>(d + at + kEntryFixedBytes - 2);
    if (ns > persistence::HistoryEntry::kMaxShapePoints) return std::string::npos;
    at += kEntryFixedBytes;
    if ((limit - at) / 12 < ns) return std::string::npos;
    at += size_t{12} * ns;
  }
  return at;
}

Result<ParsedHistory> Parse(std::span<const uint8_t> bytes) {
  const std::string what = "persistence history: ";
  if (bytes.size() < kHeaderBytes + 8)
    return Status::Corruption(what + "truncated (" + std::to_string(bytes.size()) + " bytes)");
  const uint8_t* d = bytes.data();
  if (std::memcmp(d, kMagic, 4) != 0) return Status::Corruption(what + "bad magic");
  const size_t body_end = bytes.size() - 8;
  if (LoadBytes<uint64_t>(d + body_end) != Fnv1a64(d, body_end)) return Status::Corruption(what + "checksum mismatch");
  const uint32_t version = LoadBytes<uint32_t>(d + 4);
  if (version != kFormatVersion) return Status::Unsupported(what + "format version " + std::to_string(version));
  ParsedHistory p;
  p.cell_m = LoadBytes<float>(d + 8);
  if (!(p.cell_m > 0) || !std::isfinite(p.cell_m)) return Status::Corruption(what + "bad cell size");
  const uint64_t num_cells = LoadBytes<uint64_t>(d + 12);
  if (num_cells > (body_end - kHeaderBytes) / 12) return Status::Corruption(what + "cell count exceeds the data");
  p.cells.reserve(static_cast<size_t>(num_cells));
  size_t at = kHeaderBytes;
  for (uint64_t c = 0; c < num_cells; ++c) {
    if (body_end - at < 12) return Status::Corruption(what + "truncated cell " + std::to_string(c));
    CellSpan s;
    s.cx = LoadBytes<int32_t>(d + at);
    s.cy = LoadBytes<int32_t>(d + at + 4);
    s.entries = LoadBytes<uint32_t>(d + at + 8);
    s.begin = at + 12;
    s.end = SkipEntries(d, s.begin, body_end, s.entries);
    if (s.end == std::string::npos) return Status::Corruption(what + "entries of cell " + std::to_string(c) + " exceed the data");
    at = s.end;
    p.cells.push_back(s);
  }
  if (at != body_end) return Status::Corruption(what + std::to_string(body_end - at) + " trailing bytes");
  return p;
}

// A cell's new content: entry counts and byte chunks (pointing into the parsed buffers).
struct CellOut {
  uint32_t entries = 0;
  std::vector<std::pair<const uint8_t*, size_t>> chunks;
};

std::vector<uint8_t> Write(float cell_m, const std::map<std::pair<int32_t, int32_t>, CellOut>& cells) {
  std::vector<uint8_t> out;
  size_t total = kHeaderBytes + 8;
  for (const auto& [k, c] : cells) {
    total += 12;
    for (const auto& ch : c.chunks) total += ch.second;
  }
  out.reserve(total);
  for (char c : kMagic) PutBytes(out, static_cast<uint8_t>(c));
  PutBytes(out, kFormatVersion);
  PutBytes(out, cell_m);
  PutBytes(out, static_cast<uint64_t>(cells.size()));
  for (const auto& [k, c] : cells) {
    PutBytes(out, k.first);
    PutBytes(out, k.second);
    PutBytes(out, c.entries);
    for (const auto& [ptr, n] : c.chunks) out.insert(out.end(), ptr, ptr + n);
  }
  PutBytes(out, Fnv1a64(out.data(), out.size()));
  return out;
}

}  // namespace

float SessionSensorRangeM(const MapInput& session) {
  if (session.single_map || session.T_frame_scan.empty()) return 0.0f;
  const PointCloud& c = session.cloud;
  if (c.scan_index.size() != c.size()) return 0.0f;
  std::vector<Eigen::Vector3f> origins(session.T_frame_scan.size());
  for (size_t i = 0; i < origins.size(); ++i) origins[i] = session.T_frame_scan[i].translation().cast<float>();
  float max_sq = 0.0f;
  for (size_t i = 0; i < c.size(); ++i) {
    const uint32_t s = c.scan_index[i];
    if (s >= origins.size()) continue;
    max_sq = std::max(max_sq, (c.points[i] - origins[s]).squaredNorm());
  }
  return std::sqrt(max_sq);
}

Eigen::AlignedBox2d SessionRegion(const MapInput& session, const Isometry3d& T_map_session, float min_margin_m) {
  Eigen::AlignedBox2d box;
  if (session.cloud.empty()) {
    box.extend(T_map_session.translation().head<2>());
  } else {
    const Eigen::AlignedBox3f b = TransformedBox(session.cloud.Bounds(), T_map_session);
    box.extend(b.min().head<2>().cast<double>());
    box.extend(b.max().head<2>().cast<double>());
  }
  for (const Isometry3d& T : session.T_frame_scan) box.extend((T_map_session * T).translation().head<2>());
  const double margin = std::max<double>(SessionSensorRangeM(session), std::max(0.0f, min_margin_m));
  box.min().array() -= margin;
  box.max().array() += margin;
  return box;
}

Eigen::AlignedBox2d SessionReach(const MapInput& session, const Isometry3d& T_map_session) {
  Eigen::AlignedBox2d box;
  if (!session.cloud.empty()) {
    const Eigen::AlignedBox3f b = TransformedBox(session.cloud.Bounds(), T_map_session);
    box.extend(b.min().head<2>().cast<double>());
    box.extend(b.max().head<2>().cast<double>());
  }
  const double range = SessionSensorRangeM(session);
  for (const Isometry3d& T : session.T_frame_scan) {
    const Eigen::Vector2d o = (T_map_session * T).translation().head<2>();
    box.extend(o - Eigen::Vector2d::Constant(range));
    box.extend(o + Eigen::Vector2d::Constant(range));
  }
  if (box.isEmpty()) box.extend(T_map_session.translation().head<2>());
  return box;
}

LocateSummary LocateInMap(const PointCloud& map, const place::PlaceDatabase& db, const MapInput& session,
                          const ProcessParams& params) {
  LocateSummary sum;
  const auto t0 = std::chrono::steady_clock::now();
  if (session.single_map || session.T_frame_scan.empty()) {
    sum.note = "not tried: the session is a single map (place recognition needs its scans)";
    return sum;
  }
  sum.tried = true;
  sum.places = db.places().size();
  auto r = place::LocateAndVerify(map, db, SensorFrameScans(session), session.T_frame_scan, params.locate);
  sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!r.ok()) {
    sum.note = "refused: " + r.status().message();
    return sum;
  }
  sum.keyframes = r->keyframes;
  sum.candidates = r->candidates.size();
  if (!r->accepted()) {
    sum.note = "refused: no candidate passed screening and the gate";
    return sum;
  }
  sum.accepted = true;
  sum.accepted_rank = r->accepted_index;
  sum.screen_share = r->candidates[r->accepted_index].screen_score;
  sum.T_map_session = r->alignment()->T_map_session;
  return sum;
}

bool BoxContains(const Eigen::AlignedBox2d& outer, const Eigen::AlignedBox2d& inner) { return outer.contains(inner); }

PointCloud CropToRegion(const PointCloud& cloud, const Eigen::AlignedBox2d& box) {
  std::vector<uint8_t> keep(cloud.size());
  for (size_t i = 0; i < keep.size(); ++i) {
    const Eigen::Vector3f& p = cloud.points[i];
    keep[i] = p.x() >= box.min().x() && p.x() <= box.max().x() && p.y() >= box.min().y() && p.y() <= box.max().y();
  }
  return cloud.Filter(keep);
}

Result<persistence::PersistenceHistory> HistoryInRegion(std::span<const uint8_t> bytes,
                                                        const Eigen::AlignedBox2d& box) {
  MAPKEEP_ASSIGN_OR_RETURN(ParsedHistory p, Parse(bytes));
  const double s = p.cell_m;
  std::map<std::pair<int32_t, int32_t>, CellOut> cells;
  for (const CellSpan& c : p.cells) {
    // The cell's square [cx s, (cx+1) s) x [cy s, (cy+1) s) overlaps the box.
    if (c.cx * s > box.max().x() || (c.cx + 1.0) * s < box.min().x() || c.cy * s > box.max().y() ||
        (c.cy + 1.0) * s < box.min().y())
      continue;
    CellOut& o = cells[{c.cx, c.cy}];
    o.entries += c.entries;
    o.chunks.emplace_back(bytes.data() + c.begin, c.end - c.begin);
  }
  const std::vector<uint8_t> region = Write(p.cell_m, cells);
  return persistence::PersistenceHistory::Deserialize(region);
}

Result<std::vector<uint8_t>> AppendHistoryEvidence(std::span<const uint8_t> base,
                                                   const persistence::PersistenceHistory& before,
                                                   const persistence::PersistenceHistory& after) {
  const std::vector<uint8_t> before_bytes = before.Serialize(), after_bytes = after.Serialize();
  MAPKEEP_ASSIGN_OR_RETURN(ParsedHistory pb, Parse(before_bytes));
  MAPKEEP_ASSIGN_OR_RETURN(ParsedHistory pa, Parse(after_bytes));
  if (pb.cell_m != pa.cell_m) return Status::InvalidArgument("persistence history: cell sizes differ before and after the session");
  std::map<std::pair<int32_t, int32_t>, uint32_t> had;
  for (const CellSpan& c : pb.cells) had[{c.cx, c.cy}] += c.entries;
  ParsedHistory pbase;
  pbase.cell_m = pa.cell_m;
  if (!base.empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(pbase, Parse(base));
    if (pbase.cell_m != pa.cell_m)
      return Status::InvalidArgument("persistence history: the map's history has " + std::to_string(pbase.cell_m) +
                                     " m cells, the session's " + std::to_string(pa.cell_m) + " m");
  }
  std::map<std::pair<int32_t, int32_t>, CellOut> cells;
  for (const CellSpan& c : pbase.cells) {
    CellOut& o = cells[{c.cx, c.cy}];
    o.entries += c.entries;
    o.chunks.emplace_back(base.data() + c.begin, c.end - c.begin);
  }
  for (const CellSpan& c : pa.cells) {
    auto it = had.find({c.cx, c.cy});
    const uint32_t old = it == had.end() ? 0 : it->second;
    if (c.entries < old)
      return Status::InvalidArgument("persistence history: cell (" + std::to_string(c.cx) + "," + std::to_string(c.cy) +
                                     ") lost entries in the session (" + std::to_string(old) + " -> " +
                                     std::to_string(c.entries) + ")");
    if (c.entries == old) continue;
    const size_t from = SkipEntries(after_bytes.data(), c.begin, c.end, old);
    CellOut& o = cells[{c.cx, c.cy}];
    o.entries += c.entries - old;
    o.chunks.emplace_back(after_bytes.data() + from, c.end - from);
  }
  return Write(pa.cell_m, cells);
}

}  // namespace mapkeep::pipeline
