// KITTI .bin scans, SemanticKITTI .label files, KITTI pose files.

#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "core/io/cloud_io.h"
#include "core/io/io_internal.h"

namespace mapkeep::io {

namespace internal {

Result<PointCloud> ParseKittiBinImpl(const uint8_t* data, size_t size, const std::string& name,
                                     ReadReport* report, const DecodeOptions& opts) {
  if (size % 16 != 0)
    return Status::InvalidArgument(name + ": size " + std::to_string(size) +
                                   " bytes is not a multiple of 16 (x y z intensity float32)");
  const size_t n = size / 16;
  ReadReport local;
  ReadReport* rep = report ? report : &local;
  *rep = ReadReport{};
  rep->fields_in_file = {"x", "y", "z", "intensity"};
  PointCloud cloud;
  AllocateUninit(&cloud.points, n);
  AllocateUninit(&cloud.intensity, n);
  for (size_t i = 0; i < n; ++i) {
    std::memcpy(cloud.points[i].data(), data + 16 * i, 12);
    std::memcpy(&cloud.intensity[i], data + 16 * i + 12, 4);
  }
  FinishCloud(&cloud, rep, opts);
  return cloud;
}

}  // namespace internal

Result<PointCloud> ReadKittiBin(const std::string& path, ReadReport* report) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  return internal::ParseKittiBinImpl(file.data(), file.size(), path, report, {});
}

Status WriteKittiBin(const std::string& path, const PointCloud& cloud) {
  const std::string problem = cloud.Validate();
  if (!problem.empty()) return Status::InvalidArgument(path + ": cloud is inconsistent: " + problem);
  const size_t n = cloud.size();
  std::vector<uint8_t> out;
  internal::AllocateUninit(&out, 16 * n);
  for (size_t i = 0; i < n; ++i) {
    std::memcpy(out.data() + 16 * i, cloud.points[i].data(), 12);
    const float v = cloud.has_intensity() ? cloud.intensity[i] : 0.0f;
    std::memcpy(out.data() + 16 * i + 12, &v, 4);
  }
  return WriteFileAtomic(path, out.data(), out.size());
}

Result<std::vector<uint32_t>> ReadLabelFile(const std::string& path, size_t expected_count) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  if (file.size() % 4 != 0)
    return Status::InvalidArgument(path + ": size " + std::to_string(file.size()) +
                                   " bytes is not a multiple of 4 (uint32 labels)");
  const size_t n = file.size() / 4;
  if (expected_count != 0 && n != expected_count)
    return Status::InvalidArgument(path + ": has " + std::to_string(n) + " labels, expected " +
                                   std::to_string(expected_count));
  std::vector<uint32_t> labels;
  internal::AllocateUninit(&labels, n);
  if (n) std::memcpy(labels.data(), file.data(), 4 * n);
  return labels;
}

Status WriteLabelFile(const std::string& path, const std::vector<uint32_t>& labels) {
  return WriteFileAtomic(path, labels.data(), labels.size() * 4);
}

Result<std::vector<Isometry3d>> ReadKittiPoses(const std::string& path) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  std::vector<Isometry3d> poses;
  const auto* d = file.data();
  const size_t size = file.size();
  size_t pos = 0;
  size_t line_no = 0;
  while (pos < size) {
    size_t end = pos;
    while (end < size && d[end] != '\n') ++end;
    std::string_view line(reinterpret_cast<const char*>(d + pos), end - pos);
    pos = end < size ? end + 1 : end;
    ++line_no;
    const auto toks = internal::SplitWs(line);
    if (toks.empty() || toks[0][0] == '#') continue;
    const std::string where = path + ":" + std::to_string(line_no);
    if (toks.size() != 12)
      return Status::InvalidArgument(where + ": expected 12 numbers (3x4 row-major pose), found " +
                                     std::to_string(toks.size()));
    double m[12];
    for (size_t k = 0; k < 12; ++k) {
      if (!internal::ParseDouble(toks[k], &m[k]))
        return Status::InvalidArgument(where + ": '" + std::string(toks[k]) + "' is not a number");
    }
    MAPKEEP_ASSIGN_OR_RETURN(Isometry3d T, FromRowMajor12(m, where));
    poses.push_back(T);
  }
  return poses;
}

Status WriteKittiPoses(const std::string& path, const std::vector<Isometry3d>& poses) {
  std::string text;
  char buf[64];
  for (const auto& T : poses) {
    const auto m = ToRowMajor12(T);
    for (size_t k = 0; k < 12; ++k) {
      std::snprintf(buf, sizeof(buf), "%.17g", m[k]);
      if (k) text += ' ';
      text += buf;
    }
    text += '\n';
  }
  return WriteFileAtomic(path, text.data(), text.size());
}

}  // namespace mapkeep::io
