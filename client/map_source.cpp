#include "client/map_source.h"

#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <functional>
#include <fstream>
#include <random>
#include <sstream>

#include "client/map_service.h"
#include "core/io/cloud_io.h"

namespace mapkeep::cli {
namespace fs = std::filesystem;

Result<std::optional<StoreRef>> ParseStoreRef(const std::string& arg) {
  constexpr std::string_view kPrefix = "store:";
  if (arg.rfind(kPrefix, 0) != 0) return std::optional<StoreRef>();
  std::string rest = arg.substr(kPrefix.size());
  StoreRef r;
  const size_t at = rest.find('@');
  r.map = rest.substr(0, at);
  if (at != std::string::npos) {
    r.version = rest.substr(at + 1);
    if (r.version.empty()) return Status::InvalidArgument("'" + arg + "': nothing after '@' (store:NAME[@VERSION])");
  }
  if (r.map.empty()) return Status::InvalidArgument("'" + arg + "': no map name (store:NAME[@VERSION])");
  return std::optional<StoreRef>(r);
}

Result<std::string> TargetMapName(const std::string& arg) {
  MAPKEEP_ASSIGN_OR_RETURN(auto ref, ParseStoreRef(arg));
  if (!ref) return arg;
  if (!ref->version.empty())
    return Status::InvalidArgument("'" + arg + "': a new version goes on the head; give store:" + ref->map + " without @VERSION");
  return ref->map;
}

namespace {

// The header of a binary file that ReadMapFileInBox can read in chunks: its bytes up to the
// data, the record size, the record count, and a function giving the header of a chunk.
struct ChunkedLayout {
  size_t header_bytes = 0;
  size_t record_bytes = 0;
  uint64_t records = 0;
  std::function<std::string(uint64_t)> chunk_header;
  std::string why_not;  // empty when chunked reading applies
};

ChunkedLayout NotChunked(const char* why) {
  ChunkedLayout l;
  l.why_not = why;
  return l;
}

std::vector<std::string> Split(const std::string& line) {
  std::istringstream in(line);
  std::vector<std::string> toks;
  for (std::string t; in >> t;) toks.push_back(t);
  return toks;
}

// Header lines up to (and including) the one for which `last(tokens)` is true; nullopt when
// not found in the first 1 MiB.
std::optional<std::vector<std::string>> HeaderLines(std::ifstream& f, size_t* bytes,
                                                    const std::function<bool(const std::vector<std::string>&)>& last) {
  std::vector<std::string> lines;
  std::string line;
  *bytes = 0;
  while (*bytes < (size_t{1} << 20) && std::getline(f, line)) {
    *bytes += line.size() + 1;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    lines.push_back(line);
    if (last(Split(line))) return lines;
  }
  return std::nullopt;
}

size_t PlyTypeBytes(const std::string& t) {
  if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
  if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
  if (t == "int" || t == "uint" || t == "float" || t == "int32" || t == "uint32" || t == "float32") return 4;
  if (t == "double" || t == "float64") return 8;
  return 0;
}

ChunkedLayout PlyLayout(std::ifstream& f) {
  ChunkedLayout l;
  auto lines = HeaderLines(f, &l.header_bytes, [](const auto& t) { return !t.empty() && t[0] == "end_header"; });
  if (!lines) return NotChunked("no PLY header");
  bool little = false, in_vertex = false, vertex_seen = false;
  size_t vertex_line = 0;
  for (size_t i = 0; i < lines->size(); ++i) {
    const auto t = Split((*lines)[i]);
    if (t.empty()) continue;
    if (t[0] == "format") little = t.size() >= 2 && t[1] == "binary_little_endian";
    if (t[0] == "element") {
      if (t.size() != 3) return NotChunked("malformed element line");
      in_vertex = t[1] == "vertex";
      if (in_vertex) {
        if (i == 0 || vertex_seen) return NotChunked("unexpected vertex element");
        vertex_seen = true;
        vertex_line = i;
        l.records = std::strtoull(t[2].c_str(), nullptr, 10);
      } else if (!vertex_seen) {
        return NotChunked("an element before the vertices");
      }
    }
    if (t[0] == "property" && in_vertex) {
      if (t.size() != 3 || !PlyTypeBytes(t[1])) return NotChunked("a list or unknown vertex property");
      l.record_bytes += PlyTypeBytes(t[1]);
    }
  }
  if (!little) return NotChunked("not binary little-endian");
  if (!vertex_seen || l.record_bytes == 0) return NotChunked("no vertex element");
  // A chunk: the same header with its vertex count, every later element empty.
  l.chunk_header = [lines = *lines, vertex_line](uint64_t n) {
    std::string h;
    for (size_t i = 0; i < lines.size(); ++i) {
      const auto t = Split(lines[i]);
      if (i == vertex_line) h += "element vertex " + std::to_string(n) + "\n";
      else if (!t.empty() && t[0] == "element") h += "element " + t[1] + " 0\n";
      else h += lines[i] + "\n";
    }
    return h;
  };
  return l;
}

ChunkedLayout PcdLayout(std::ifstream& f) {
  ChunkedLayout l;
  auto lines = HeaderLines(f, &l.header_bytes, [](const auto& t) { return !t.empty() && t[0] == "DATA"; });
  if (!lines) return NotChunked("no PCD header");
  std::vector<size_t> sizes, counts;
  bool have_points = false;
  uint64_t width = 0, height = 1;
  for (const auto& line : *lines) {
    const auto t = Split(line);
    if (t.empty()) continue;
    if (t[0] == "SIZE")
      for (size_t i = 1; i < t.size(); ++i) sizes.push_back(std::strtoull(t[i].c_str(), nullptr, 10));
    if (t[0] == "COUNT")
      for (size_t i = 1; i < t.size(); ++i) counts.push_back(std::strtoull(t[i].c_str(), nullptr, 10));
    if (t[0] == "POINTS" && t.size() == 2) {
      have_points = true;
      l.records = std::strtoull(t[1].c_str(), nullptr, 10);
    }
    if (t[0] == "WIDTH" && t.size() == 2) width = std::strtoull(t[1].c_str(), nullptr, 10);
    if (t[0] == "HEIGHT" && t.size() == 2) height = std::strtoull(t[1].c_str(), nullptr, 10);
    if (t[0] == "DATA" && (t.size() != 2 || t[1] != "binary")) return NotChunked("not DATA binary");
  }
  if (!have_points) l.records = width * height;  // POINTS is optional (PCD 0.7: WIDTH x HEIGHT)
  if (counts.empty()) counts.assign(sizes.size(), 1);
  if (sizes.empty() || counts.size() != sizes.size()) return NotChunked("malformed SIZE/COUNT");
  for (size_t i = 0; i < sizes.size(); ++i) l.record_bytes += sizes[i] * counts[i];
  l.chunk_header = [lines = *lines](uint64_t n) {
    std::string h;
    for (const auto& line : lines) {
      const auto t = Split(line);
      if (!t.empty() && t[0] == "WIDTH") h += "WIDTH " + std::to_string(n) + "\n";
      else if (!t.empty() && t[0] == "HEIGHT") h += "HEIGHT 1\n";
      else if (!t.empty() && t[0] == "POINTS") h += "POINTS " + std::to_string(n) + "\n";
      else h += line + "\n";
    }
    return h;
  };
  return l;
}

PointCloud Crop(const PointCloud& c, const BBox2& b) {
  std::vector<uint8_t> keep(c.size());
  for (size_t i = 0; i < keep.size(); ++i) {
    const Eigen::Vector3f& p = c.points[i];
    keep[i] = p.x() >= b.x0 && p.x() <= b.x1 && p.y() >= b.y0 && p.y() <= b.y1;
  }
  return c.Filter(keep);
}

}  // namespace

Result<MapFileRegion> ReadMapFileInBox(const std::string& path, const BBox2& box, size_t chunk_points) {
  MapFileRegion out;
  std::string ext = fs::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  ChunkedLayout layout;
  {
    std::ifstream f(path, std::ios::binary);
    if (!f) return Status::NotFound(path + ": cannot open");
    if (ext == ".ply") layout = PlyLayout(f);
    else if (ext == ".pcd") layout = PcdLayout(f);
    else layout.why_not = "not a PLY or PCD file";
  }
  std::error_code ec;
  const uint64_t file_bytes = fs::file_size(path, ec);
  if (layout.why_not.empty() && !ec && layout.record_bytes &&
      (file_bytes < layout.header_bytes || (file_bytes - layout.header_bytes) / layout.record_bytes < layout.records))
    return Status::Corruption(path + ": truncated: " + std::to_string(layout.records) + " records of " +
                              std::to_string(layout.record_bytes) + " bytes announced, " +
                              std::to_string(file_bytes) + " bytes in the file");
  if (!layout.why_not.empty() || ec) {
    io::ReadReport rep;
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud whole, io::ReadCloud(path, &rep));
    out.points_in_file = rep.points_in_file;
    out.dropped_non_finite = rep.dropped_non_finite;
    out.cloud = Crop(whole, box);
    out.why_whole = ec ? ec.message() : layout.why_not;
    return out;
  }
  out.streamed = true;
  std::ifstream f(path, std::ios::binary);
  f.seekg(static_cast<std::streamoff>(layout.header_bytes));
  const size_t per_chunk = std::max<size_t>(1, chunk_points);
  std::vector<uint8_t> buf;
  bool first = true;
  for (uint64_t done = 0; done < layout.records || first;) {
    const uint64_t n = std::min<uint64_t>(per_chunk, layout.records - done);
    const std::string header = layout.chunk_header(n);
    buf.resize(header.size() + n * layout.record_bytes);
    std::memcpy(buf.data(), header.data(), header.size());
    if (n && !f.read(reinterpret_cast<char*>(buf.data() + header.size()), static_cast<std::streamsize>(n * layout.record_bytes)))
      return Status::Corruption(path + ": truncated at record " + std::to_string(done));
    io::ReadReport rep;
    const std::string name = path + " (records " + std::to_string(done) + "..)";
    auto chunk = ext == ".ply" ? io::ParsePly(buf.data(), buf.size(), name, &rep) : io::ParsePcd(buf.data(), buf.size(), name, &rep);
    if (!chunk.ok()) return chunk.status();
    out.points_in_file += rep.points_in_file;
    out.dropped_non_finite += rep.dropped_non_finite;
    PointCloud kept = Crop(*chunk, box);
    if (first) out.cloud = std::move(kept);
    else out.cloud.Append(kept);
    first = false;
    done += n;
  }
  return out;
}

MapSource::MapSource(MapSource&& o) noexcept { *this = std::move(o); }
MapSource& MapSource::operator=(MapSource&& o) noexcept {
  std::swap(path_, o.path_);
  std::swap(temp_dir_, o.temp_dir_);
  std::swap(ref_, o.ref_);
  std::swap(exported_points_, o.exported_points_);
  return *this;
}
MapSource::~MapSource() {
  if (!temp_dir_.empty()) {
    std::error_code ec;
    fs::remove_all(temp_dir_, ec);
  }
}

Result<MapSource> MapSource::Resolve(const Globals& g, const std::string& arg, const std::string& what,
                                     std::optional<BBox2> bbox) {
  MapSource s;
  auto ref = ParseStoreRef(arg);
  if (!ref.ok()) return ref.status().WithContext(what);
  if (!*ref) {
    std::error_code ec;
    if (!fs::exists(arg, ec))
      return Status::NotFound(what + " " + arg + ": no such file or directory (a map file, a session directory or store:NAME[@VERSION])");
    s.path_ = arg;
    return s;
  }
  if (g.store.empty() && g.server.empty())
    return Status::InvalidArgument(what + " " + arg + ": a store version needs --store DIR or --server tcp://HOST:PORT");
  StoreRef r = **ref;
  auto service = OpenMapService(g);
  if (!service.ok()) return service.status().WithContext(what);
  std::optional<uint32_t> version;
  if (!r.version.empty()) {
    if (r.version.find_first_not_of("0123456789") == std::string::npos && r.version.size() <= 9) {
      version = static_cast<uint32_t>(std::stoul(r.version));
    } else {  // a tag label
      auto versions = (*service)->ListVersions(r.map);
      if (!versions.ok()) return versions.status().WithContext(what + " " + arg);
      for (const auto& v : (*versions)["versions"])
        for (const auto& t : v["tags"])
          if (t == r.version) version = v["version"].get<uint32_t>();
      if (!version) return Status::NotFound(what + " " + arg + ": map '" + r.map + "' has no version or tag '" + r.version + "'");
    }
  }
  std::random_device rd;
  s.temp_dir_ = (fs::temp_directory_path() / ("mapkeep-src-" + std::to_string(getpid()) + "-" + std::to_string(rd()))).string();
  std::error_code ec;
  fs::create_directories(s.temp_dir_, ec);
  if (ec) return Status::IoError(s.temp_dir_ + ": " + ec.message());
  s.path_ = s.temp_dir_ + "/" + r.map + ".pcd";
  auto done = (*service)->Export(r.map, version, bbox, s.path_, nullptr);
  if (!done.ok()) return done.status().WithContext(what + " " + arg);
  r.version = std::to_string((*done)["version"].get<uint32_t>());
  s.exported_points_ = done->value("points", uint64_t{0});
  s.ref_ = r;
  return s;
}

void ResolveOrExit(const Globals& g, std::string* arg, const std::string& what, std::vector<MapSource>* keep) {
  if (arg->empty()) return;
  auto s = MapSource::Resolve(g, *arg, what);
  if (!s.ok()) Exit(PrintError(g, s.status()));
  *arg = s->path();
  keep->push_back(std::move(*s));
}

}  // namespace mapkeep::cli
