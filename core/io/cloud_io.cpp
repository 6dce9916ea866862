// ReadCloud / WriteCloud: dispatch on the file extension.

#include "core/io/cloud_io.h"

#include "core/io/io_internal.h"

namespace mapkeep::io {
namespace {

std::string Extension(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  const size_t dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  return internal::Lower(path.substr(dot));
}

}  // namespace

namespace internal {

Result<PointCloud> ReadCloudImpl(const std::string& path, ReadReport* report,
                                 const DecodeOptions& opts) {
  const std::string ext = Extension(path);
  if (ext == ".laz") return ReadLas(path, report);  // the Unsupported message
  if (ext != ".pcd" && ext != ".ply" && ext != ".bin" && ext != ".las")
    return Status::Unsupported(path + ": unknown point-cloud extension '" + ext +
                               "' (expected .pcd, .ply, .bin, .las)");
  MAPKEEP_ASSIGN_OR_RETURN(auto file, MapFile(path));
  if (ext == ".pcd") return ParsePcdImpl(file.data(), file.size(), path, report, opts);
  if (ext == ".ply") return ParsePlyImpl(file.data(), file.size(), path, report, opts);
  if (ext == ".bin") return ParseKittiBinImpl(file.data(), file.size(), path, report, opts);
  return ParseLasImpl(file.data(), file.size(), path, report, nullptr, opts);
}

}  // namespace internal

Result<PointCloud> ReadCloud(const std::string& path, ReadReport* report) {
  return internal::ReadCloudImpl(path, report, {});
}

Status WriteCloud(const std::string& path, const PointCloud& cloud) {
  const std::string ext = Extension(path);
  if (ext == ".pcd") return WritePcd(path, cloud, PcdEncoding::kBinary);
  if (ext == ".ply") return WritePly(path, cloud, true);
  if (ext == ".bin") return WriteKittiBin(path, cloud);
  return Status::Unsupported(path + ": cannot write extension '" + ext +
                             "' (expected .pcd, .ply, .bin)");
}

}  // namespace mapkeep::io
