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
  return sc;
}

float ScanContextDistance(const ScanContext& a, const ScanContext& b, int* best_shift) {
  const int R = a.rings, S = a.sectors;
  float best = 2.0f;
  int arg = 0;
  for (int shift = 0; shift < S; ++shift) {
    double sum = 0;
    int cols = 0;
    for (int s = 0; s < S; ++s) {
      const int sb = (s + shift) % S;
      double dot = 0, na = 0, nb = 0;
      for (int r = 0; r < R; ++r) {
        const float va = a.grid[static_cast<size_t>(r) * S + s], vb = b.grid[static_cast<size_t>(r) * S + sb];
        dot += va * vb;
        na += va * va;
        nb += vb * vb;
      }
      if (na == 0 || nb == 0) continue;
      sum += 1.0 - dot / std::sqrt(na * nb);
      ++cols;
    }
    const float d = cols ? static_cast<float>(sum / cols) : 1.0f;
    if (d < best) best = d, arg = shift;
  }
  if (best_shift) *best_shift = arg;
  return best;
}

}  // namespace mapkeep::bench
