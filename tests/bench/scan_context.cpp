#include "tests/bench/scan_context.h"

#include <algorithm>
#include <cmath>

namespace mapkeep::bench {

ScanContext MakeScanContext(const std::vector<Eigen::Vector3f>& points, const ScanContextParams& p) {
  ScanContext sc;
  sc.rings = p.rings;
  sc.sectors = p.sectors;
  sc.grid.assign(static_cast<size_t>(p.rings) * p.sectors, 0.0f);
  for (const auto& q : points) {
    const float r = std::hypot(q.x(), q.y());
    if (r >= p.max_radius_m || r < 1e-3f) continue;
    float a = std::atan2(q.y(), q.x());
    if (a < 0) a += 2.0f * static_cast<float>(M_PI);
    const int ring = std::min(p.rings - 1, static_cast<int>(r / p.max_radius_m * p.rings));
    const int sec = std::min(p.sectors - 1, static_cast<int>(a / (2.0f * static_cast<float>(M_PI)) * p.sectors));
    float& v = sc.grid[static_cast<size_t>(ring) * p.sectors + sec];
    v = std::max(v, q.z() + p.z_offset_m);
  }
  sc.ring_key.resize(p.rings);
  for (int r = 0; r < p.rings; ++r) {
    int occ = 0;
    for (int s = 0; s < p.sectors; ++s) occ += sc.grid[static_cast<size_t>(r) * p.sectors + s] > 0;
    sc.ring_key[r] = static_cast<float>(occ) / p.sectors;
  }
  sc.sector_key.assign(p.sectors, 0.0f);
  for (int s = 0; s < p.sectors; ++s) {
    float m = 0;
    for (int r = 0; r < p.rings; ++r) m += sc.grid[static_cast<size_t>(r) * p.sectors + s];
    sc.sector_key[s] = m / p.rings;
  }
  sc.unit_cols.assign(static_cast<size_t>(p.rings) * p.sectors, 0.0f);
  sc.col_valid.assign(p.sectors, 0);
  for (int s = 0; s < p.sectors; ++s) {
    double n = 0;
    for (int r = 0; r < p.rings; ++r) n += static_cast<double>(sc.grid[static_cast<size_t>(r) * p.sectors + s]) * sc.grid[static_cast<size_t>(r) * p.sectors + s];
    if (n <= 0) continue;
    sc.col_valid[s] = 1;
    const float inv = static_cast<float>(1.0 / std::sqrt(n));
    for (int r = 0; r < p.rings; ++r)
      sc.unit_cols[static_cast<size_t>(s) * p.rings + r] = sc.grid[static_cast<size_t>(r) * p.sectors + s] * inv;
  }
  return sc;
}

namespace {
float DistanceAtShift(const ScanContext& a, const ScanContext& b, int shift) {
  const int R = a.rings, S = a.sectors;
  double sum = 0;
  int cols = 0;
  for (int s = 0; s < S; ++s) {
    const int sb = ((s + shift) % S + S) % S;
    if (!a.col_valid[s] || !b.col_valid[sb]) continue;
    const float* ca = &a.unit_cols[static_cast<size_t>(s) * R];
    const float* cb = &b.unit_cols[static_cast<size_t>(sb) * R];
    float dot = 0;
    for (int r = 0; r < R; ++r) dot += ca[r] * cb[r];
    sum += 1.0 - dot;
    ++cols;
  }
  return cols ? static_cast<float>(sum / cols) : 1.0f;
}
}  // namespace

float ScanContextDistance(const ScanContext& a, const ScanContext& b, int* best_shift) {
  const int S = a.sectors;
  float best = 2.0f;
  int arg = 0;
  for (int shift = 0; shift < S; ++shift) {
    const float d = DistanceAtShift(a, b, shift);
    if (d < best) best = d, arg = shift;
  }
  if (best_shift) *best_shift = arg;
  return best;
}


float ScanContextDistanceFast(const ScanContext& a, const ScanContext& b, int search) {
  const int S = a.sectors;
  int arg = 0;
  float best_e = 1e30f;
  for (int shift = 0; shift < S; ++shift) {
    float e = 0;
    for (int s = 0; s < S; ++s) {
      const float d = a.sector_key[s] - b.sector_key[(s + shift) % S];
      e += std::abs(d);
    }
    if (e < best_e) best_e = e, arg = shift;
  }
  float best = 2.0f;
  for (int d = -search; d <= search; ++d) best = std::min(best, DistanceAtShift(a, b, arg + d));
  return best;
}

int ScanContextQuery(const ScanContext& q, const std::vector<ScanContext>& db, int candidates,
                     float* distance) {
  if (candidates <= 0) {
    int best = -1;
    float bd = 1e9f;
    for (size_t j = 0; j < db.size(); ++j) {
      const float d = ScanContextDistanceFast(q, db[j]);
      if (d < bd) bd = d, best = static_cast<int>(j);
    }
    if (distance) *distance = bd;
    return best;
  }
  std::vector<std::pair<float, int>> keyd(db.size());
  for (size_t j = 0; j < db.size(); ++j) {
    float d = 0;
    for (size_t r = 0; r < q.ring_key.size(); ++r) {
      const float e = q.ring_key[r] - db[j].ring_key[r];
      d += e * e;
    }
    keyd[j] = {d, static_cast<int>(j)};
  }
  const size_t k = std::min(keyd.size(), static_cast<size_t>(std::max(1, candidates)));
  std::partial_sort(keyd.begin(), keyd.begin() + k, keyd.end());
  int best = -1;
  float bd = 1e9f;
  for (size_t i = 0; i < k; ++i) {
    const float d = ScanContextDistance(q, db[keyd[i].second]);
    if (d < bd) bd = d, best = keyd[i].second;
  }
  if (distance) *distance = bd;
  return best;
}

}  // namespace mapkeep::bench
