#include "core/persistence/history.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "core/common/bytes.h"

namespace mapkeep::persistence {
namespace {

constexpr char kMagic[4] = {'M', 'K', 'P', 'H'};
constexpr uint32_t kVersion = 1;

}  // namespace

size_t PersistenceHistory::num_entries() const {
  size_t n = 0;
  for (const auto& [k, v] : cells_) n += v.size();
  return n;
}

std::pair<int32_t, int32_t> PersistenceHistory::CellOf(const Eigen::Vector3f& p) const {
  return {static_cast<int32_t>(std::floor(p.x() / cell_m_)), static_cast<int32_t>(std::floor(p.y() / cell_m_))};
}

void PersistenceHistory::Add(const HistoryEntry& e) { cells_[CellOf(e.centroid_m)].push_back(e); }

std::vector<HistoryEntry> PersistenceHistory::Entries(const Eigen::Vector3f& p, float radius_m,
                                                      double before_s) const {
  std::vector<HistoryEntry> found;
  const auto [cx, cy] = CellOf(p);
  const int r = static_cast<int>(std::ceil(radius_m / cell_m_));
  for (int dx = -r; dx <= r; ++dx)
    for (int dy = -r; dy <= r; ++dy) {
      auto it = cells_.find({cx + dx, cy + dy});
      if (it == cells_.end()) continue;
      for (const HistoryEntry& e : it->second)
        if (e.time_s < before_s && (e.centroid_m - p).head<2>().norm() <= radius_m) found.push_back(e);
    }
  std::stable_sort(found.begin(), found.end(), [](const HistoryEntry& a, const HistoryEntry& b) { return a.time_s < b.time_s; });
  return found;
}

std::vector<HistoryEntry> PersistenceHistory::Lookup(const Eigen::Vector3f& p, float radius_m,
                                                     double before_s) const {
  std::vector<HistoryEntry> found = Entries(p, radius_m, before_s);
  std::sort(found.begin(), found.end(), [&](const HistoryEntry& a, const HistoryEntry& b) {
    if (a.time_s != b.time_s) return a.time_s < b.time_s;
    if (a.present != b.present) return a.present > b.present;
    return (a.centroid_m - p).squaredNorm() < (b.centroid_m - p).squaredNorm();
  });
  std::vector<HistoryEntry> out;  // one per session time: the first (present, nearest) one
  for (const HistoryEntry& e : found)
    if (out.empty() || out.back().time_s != e.time_s) out.push_back(e);
  return out;
}

std::vector<uint8_t> PersistenceHistory::Serialize() const {
  std::vector<uint8_t> out;
  for (char c : kMagic) PutBytes(out, static_cast<uint8_t>(c));
  PutBytes(out, kVersion);
  PutBytes(out, cell_m_);
  PutBytes(out, static_cast<uint64_t>(cells_.size()));
  for (const auto& [key, entries] : cells_) {
    PutBytes(out, key.first);
    PutBytes(out, key.second);
    PutBytes(out, static_cast<uint32_t>(entries.size()));
    for (const HistoryEntry& e : entries) {
      PutBytes(out, e.time_s);
      PutBytes(out, e.centroid_m.x());
      PutBytes(out, e.centroid_m.y());
      PutBytes(out, e.centroid_m.z());
      PutBytes(out, e.semantic_class);
      PutBytes(out, e.present);
      PutBytes(out, uint8_t{0});
      const size_t ns = std::min(e.shape_m.size(), HistoryEntry::kMaxShapePoints);
      PutBytes(out, static_cast<uint16_t>(ns));
      for (size_t k = 0; k < ns; ++k) {
        PutBytes(out, e.shape_m[k].x());
        PutBytes(out, e.shape_m[k].y());
        PutBytes(out, e.shape_m[k].z());
      }
    }
  }
  PutBytes(out, Fnv1a64(out.data(), out.size()));
  return out;
}

Result<PersistenceHistory> PersistenceHistory::Deserialize(const std::vector<uint8_t>& bytes) {
  const std::string what = "persistence history: ";
  if (bytes.size() < 4 + 4 + 4 + 8 + 8)
    return Status::Corruption(what + "truncated (" + std::to_string(bytes.size()) + " bytes)");
  if (std::memcmp(bytes.data(), kMagic, 4) != 0) return Status::Corruption(what + "bad magic");
  uint64_t stored;
  std::memcpy(&stored, bytes.data() + bytes.size() - 8, 8);
  if (stored != Fnv1a64(bytes.data(), bytes.size() - 8))
    return Status::Corruption(what + "checksum mismatch");
  ByteReader r(bytes.data() + 4, bytes.size() - 12);
  uint32_t version;
  float cell_m;
  uint64_t num_cells;
  if (!r.Get(&version) || !r.Get(&cell_m) || !r.Get(&num_cells))
    return Status::Corruption(what + "truncated header");
  if (version != kVersion)
    return Status::Unsupported(what + "format version " + std::to_string(version));
  if (!(cell_m > 0) || !std::isfinite(cell_m)) return Status::Corruption(what + "bad cell size");
  constexpr size_t kEntryBytes = 8 + 12 + 2 + 1 + 1 + 2;
  if (num_cells > r.remaining() / 12) return Status::Corruption(what + "cell count exceeds the data");
  PersistenceHistory h(cell_m);
  for (uint64_t c = 0; c < num_cells; ++c) {
    int32_t cx, cy;
    uint32_t n;
    if (!r.Get(&cx) || !r.Get(&cy) || !r.Get(&n)) return Status::Corruption(what + "truncated cell " + std::to_string(c));
    if (n > r.remaining() / kEntryBytes) return Status::Corruption(what + "entry count of cell " + std::to_string(c) + " exceeds the data");
    auto& entries = h.cells_[{cx, cy}];
    for (uint32_t i = 0; i < n; ++i) {
      HistoryEntry e;
      float x = 0, y = 0, z = 0;
      uint8_t reserved = 0;
      r.Get(&e.time_s);
      r.Get(&x);
      r.Get(&y);
      r.Get(&z);
      r.Get(&e.semantic_class);
      r.Get(&e.present);
      r.Get(&reserved);
      uint16_t ns = 0;
      r.Get(&ns);
      if (ns > HistoryEntry::kMaxShapePoints || ns > r.remaining() / 12)
        return Status::Corruption(what + "shape of an entry in cell " + std::to_string(c) + " exceeds the data");
      e.shape_m.resize(ns);
      for (uint16_t k = 0; k < ns; ++k) {
        float sx = 0, sy = 0, sz = 0;
        r.Get(&sx);
        r.Get(&sy);
        r.Get(&sz);
        e.shape_m[k] = {sx, sy, sz};
      }
      e.centroid_m = {x, y, z};
      entries.push_back(e);
    }
  }
  if (r.remaining() != 0) return Status::Corruption(what + std::to_string(r.remaining()) + " trailing bytes");
  return h;
}

bool PersistenceHistory::operator==(const PersistenceHistory& o) const {
  if (cell_m_ != o.cell_m_ || cells_.size() != o.cells_.size()) return false;
  auto a = cells_.begin();
  auto b = o.cells_.begin();
  for (; a != cells_.end(); ++a, ++b) {
    if (a->first != b->first || a->second.size() != b->second.size()) return false;
    for (size_t i = 0; i < a->second.size(); ++i) {
      const HistoryEntry &x = a->second[i], &y = b->second[i];
      if (x.time_s != y.time_s || x.centroid_m != y.centroid_m || x.semantic_class != y.semantic_class ||
          x.present != y.present || x.shape_m != y.shape_m)
        return false;
    }
  }
  return true;
}

}  // namespace mapkeep::persistence
