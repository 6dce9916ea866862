#pragma once
// Scan Context (Kim & Kim, IROS 2018), the place-recognition baseline of issue 9: a polar grid
// (rings x sectors) holding the maximum point height per bin; ring keys (mean occupancy per
// ring) retrieve candidates, and the distance is the minimum over column shifts of the mean
// column cosine distance. Implemented from the paper for the benchmark only.

#include <vector>

#include <Eigen/Core>

namespace mapkeep::bench {

struct ScanContextParams {
  int rings = 20;
  int sectors = 60;
  float max_radius_m = 25.0f;
  float z_offset_m = 2.0f;  // heights are z + offset (so the ground band is positive)
};

struct ScanContext {
  std::vector<float> grid;  // rings x sectors, max height (0 = empty)
  std::vector<float> ring_key;
  std::vector<float> unit_cols;  // sectors x rings: each column L2-normalised (0 if empty)
  std::vector<uint8_t> col_valid;
  std::vector<float> sector_key;  // per sector: mean over rings (the authors' "variant key")
  int rings = 0, sectors = 0;
};

/// points in the sensor frame (x forward, z up).
ScanContext MakeScanContext(const std::vector<Eigen::Vector3f>& points, const ScanContextParams& p = {});
/// Minimum over sector shifts of the mean column cosine distance (0 = same), and the shift.
float ScanContextDistance(const ScanContext& a, const ScanContext& b, int* best_shift = nullptr);

/// The same distance over the shifts within +-search of the one that best aligns the sector
/// keys (the authors' fast alignment, SC-A-LOAM's fastAlignUsingVkey).
float ScanContextDistanceFast(const ScanContext& a, const ScanContext& b, int search = 3);

/// Retrieval as in the paper: the `candidates` database entries nearest in ring key (L2),
/// then the full distance; `candidates` <= 0: every entry with the fast-aligned distance.
/// Returns the best index (-1 if db empty) and its distance.
int ScanContextQuery(const ScanContext& q, const std::vector<ScanContext>& db, int candidates,
                     float* distance);

}  // namespace mapkeep::bench
