// Autoware divided PCD map writer (autoware.h).

#include "core/io/autoware.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>

#include "core/io/cloud_io.h"
#include "core/io/io_internal.h"

namespace mapkeep::io {
namespace {

namespace fs = std::filesystem;

std::string Trim(std::string_view s) {
  size_t a = 0, b = s.size();
  while (a < b && (s[a] == ' ' || s[a] == '\t' || s[a] == '\r')) ++a;
  while (b > a && (s[b - 1] == ' ' || s[b - 1] == '\t' || s[b - 1] == '\r')) --b;
  return std::string(s.substr(a, b - a));
}

}  // namespace

Result<AutowareExport> WriteAutowareMap(const std::string& dir, const PointCloud& cloud,
                                        int grid_m) {
  if (grid_m < 1)
    return Status::InvalidArgument("autoware grid must be at least 1 m (got " +
                                   std::to_string(grid_m) + ")");
  const std::string problem = cloud.Validate();
  if (!problem.empty()) return Status::InvalidArgument(dir + ": inconsistent map: " + problem);
  // Tile key -> point indices.
  std::map<std::pair<int64_t, int64_t>, std::vector<uint32_t>> tiles;
  for (size_t i = 0; i < cloud.size(); ++i) {
    const Eigen::Vector3f& p = cloud.points[i];
    if (!p.allFinite()) continue;
    const int64_t tx = static_cast<int64_t>(std::floor(static_cast<double>(p.x()) / grid_m));
    const int64_t ty = static_cast<int64_t>(std::floor(static_cast<double>(p.y()) / grid_m));
    tiles[{tx, ty}].push_back(static_cast<uint32_t>(i));
  }
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return Status::IoError(dir + ": cannot create: " + ec.message());
  AutowareExport out;
  out.grid_m = grid_m;
  std::string yaml = "x_resolution: " + std::to_string(grid_m) +
                     "\ny_resolution: " + std::to_string(grid_m) + "\n";
  for (const auto& [key, idx] : tiles) {
    AutowareTile t;
    t.x_min = key.first * grid_m;
    t.y_min = key.second * grid_m;
    t.file = std::to_string(t.x_min) + "_" + std::to_string(t.y_min) + ".pcd";
    t.points = idx.size();
    PointCloud tile;
    tile.points.reserve(idx.size());
    tile.intensity.reserve(idx.size());
    for (uint32_t i : idx) {
      tile.points.push_back(cloud.points[i]);
      tile.intensity.push_back(cloud.has_intensity() ? cloud.intensity[i] : 0.0f);
    }
    MAPKEEP_RETURN_IF_ERROR(WritePcd(dir + "/" + t.file, tile, PcdEncoding::kBinary));
    yaml += t.file + ": [" + std::to_string(t.x_min) + ", " + std::to_string(t.y_min) + "]\n";
    out.points += t.points;
    out.tiles.push_back(std::move(t));
  }
  MAPKEEP_RETURN_IF_ERROR(
      WriteFileAtomic(dir + "/pointcloud_map_metadata.yaml", yaml.data(), yaml.size()));
  return out;
}

Result<AutowareMetadata> ReadAutowareMetadata(const std::string& path) {
  MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadFileBytes(path, 64u << 20));
  const std::string text(bytes.begin(), bytes.end());
  AutowareMetadata m;
  size_t pos = 0, line_no = 0;
  bool have_x = false, have_y = false;
  while (pos <= text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    std::string line = text.substr(pos, end - pos);
    pos = end + 1;
    ++line_no;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line = line.substr(0, hash);
    line = Trim(line);
    if (line.empty()) continue;
    const std::string where = path + ":" + std::to_string(line_no);
    const size_t colon = line.find(':');
    if (colon == std::string::npos)
      return Status::InvalidArgument(where + ": expected 'key: value'");
    const std::string key = Trim(std::string_view(line).substr(0, colon));
    const std::string value = Trim(std::string_view(line).substr(colon + 1));
    if (key == "x_resolution" || key == "y_resolution") {
      double v = 0;
      if (!internal::ParseDouble(value, &v) || !(v > 0))
        return Status::InvalidArgument(where + ": " + key + " must be a positive number");
      (key[0] == 'x' ? m.x_resolution : m.y_resolution) = v;
      (key[0] == 'x' ? have_x : have_y) = true;
      continue;
    }
    if (value.size() < 2 || value.front() != '[' || value.back() != ']')
      return Status::InvalidArgument(where + ": '" + key + "' must map to [x_min, y_min]");
    const std::string inner = value.substr(1, value.size() - 2);
    const size_t comma = inner.find(',');
    double x = 0, y = 0;
    if (comma == std::string::npos || !internal::ParseDouble(Trim(inner.substr(0, comma)), &x) ||
        !internal::ParseDouble(Trim(inner.substr(comma + 1)), &y))
      return Status::InvalidArgument(where + ": '" + key + "' must map to [x_min, y_min]");
    AutowareTile t;
    t.file = key;
    t.x_min = static_cast<int64_t>(std::llround(x));
    t.y_min = static_cast<int64_t>(std::llround(y));
    m.tiles.push_back(std::move(t));
  }
  if (!have_x || !have_y)
    return Status::InvalidArgument(path + ": missing x_resolution or y_resolution");
  return m;
}

}  // namespace mapkeep::io
