// `mapkeep export` in every format: PCD/PLY/KITTI .bin through MapService::Export as before;
// LAS 1.4 (point format 6, classification from labels, the map's CRS as an OGC WKT VLR) and
// Autoware's divided PCD map (tiles + pointcloud_map_metadata.yaml) from a PCD export of the
// same version, so both work for a local store and for --server.

#include <stdlib.h>

#include <filesystem>

#include "client/map_service.h"
#include "core/io/autoware.h"
#include "core/io/cloud_io.h"

namespace mapkeep::cli {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::string LowerExt(const std::string& path) {
  std::string e = fs::path(path).extension().string();
  for (char& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

// The map's CRS as WKT: metadata "crs_wkt" (or "crs" when it holds WKT, i.e. not "EPSG:n").
std::string CrsWkt(MapService& s, const std::string& map) {
  auto maps = s.ListMaps();
  if (!maps.ok()) return "";
  for (const auto& m : maps->value("maps", json::array())) {
    if (m.value("name", "") != map) continue;
    const json meta = m.value("metadata", json::object());
    if (!meta.is_object()) return "";
    if (meta.contains("crs_wkt") && meta["crs_wkt"].is_string()) return meta["crs_wkt"];
    if (meta.contains("crs") && meta["crs"].is_string()) {
      const std::string c = meta["crs"];
      if (c.find('[') != std::string::npos) return c;
    }
  }
  return "";
}

}  // namespace

Result<json> ExportAs(MapService& s, const std::string& map, std::optional<uint32_t> version,
                      std::optional<BBox2> bbox, const std::string& out,
                      const std::string& format_in, int grid_m, ProgressBar* bar) {
  std::string format = format_in;
  if (format.empty()) {
    const std::string e = LowerExt(out);
    format = e == ".las" ? "las" : e.empty() ? "" : e.substr(1);
    if (format.empty())
      return Status::InvalidArgument(out + ": no extension; give --format pcd|ply|las|autoware");
  }
  if (format != "pcd" && format != "ply" && format != "bin" && format != "las" &&
      format != "autoware")
    return Status::InvalidArgument("--format must be pcd, ply, las or autoware (got '" + format +
                                   "')");
  if (format == "pcd" || format == "ply" || format == "bin") {
    if (LowerExt(out) != "." + format)
      return Status::InvalidArgument(out + ": --format " + format + " needs a ." + format +
                                     " file name");
    return s.Export(map, version, bbox, out, bar);
  }
  if (format == "autoware" && grid_m < 1)
    return Status::InvalidArgument("--grid must be a whole number of metres >= 1 (got " +
                                   std::to_string(grid_m) + ")");
  // Export the version as PCD into a temporary directory, then convert.
  std::error_code ec;
  std::string tmpl = (fs::temp_directory_path(ec) / "mapkeep-export-XXXXXX").string();
  if (!mkdtemp(tmpl.data()))
    return Status::IoError("cannot create a temporary directory for the export");
  struct Cleanup {
    std::string dir;
    ~Cleanup() {
      std::error_code e;
      fs::remove_all(dir, e);
    }
  } cleanup{tmpl};
  const std::string pcd = tmpl + "/map.pcd";
  MAPKEEP_ASSIGN_OR_RETURN(json doc, s.Export(map, version, bbox, pcd, bar));
  MAPKEEP_ASSIGN_OR_RETURN(PointCloud cloud, io::ReadPcd(pcd));
  if (bar) bar->Update(0.8, "writing " + format);
  doc["path"] = out;
  doc["format"] = format;
  if (format == "las") {
    io::LasWriteOptions lo;
    lo.crs_wkt = CrsWkt(s, map);
    MAPKEEP_RETURN_IF_ERROR(io::WriteLas(out, cloud, lo));
    doc["crs_wkt"] = lo.crs_wkt.empty() ? json(nullptr) : json(lo.crs_wkt);
  } else {
    MAPKEEP_ASSIGN_OR_RETURN(io::AutowareExport ex, io::WriteAutowareMap(out, cloud, grid_m));
    json tiles = json::array();
    for (const auto& t : ex.tiles)
      tiles.push_back(
          {{"file", t.file}, {"x_min", t.x_min}, {"y_min", t.y_min}, {"points", t.points}});
    doc["grid_m"] = grid_m;
    doc["tiles"] = tiles;
    doc["metadata"] = out + "/pointcloud_map_metadata.yaml";
  }
  if (bar) bar->Update(1.0, "done");
  return doc;
}

}  // namespace mapkeep::cli
