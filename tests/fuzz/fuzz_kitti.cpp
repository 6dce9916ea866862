// libFuzzer target: KITTI .bin scans, SemanticKITTI .label files and KITTI pose files
// (through files: the first part is a .bin, the second a .label, the third poses.txt).
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <string>

#include "core/io/cloud_io.h"
#include "core/io/io_internal.h"
#include "tests/fuzz/fuzz_util.h"

namespace {
std::string TempPath(const char* name) {
  static const std::string dir = [] {
    char tmpl[] = "/tmp/mapkeep_fuzz_kitti_XXXXXX";
    const char* d = mkdtemp(tmpl);
    return std::string(d ? d : "/tmp");
  }();
  return dir + "/" + name;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto parts = mapkeep::fuzz::SplitParts(data, size, 3);
  if (!parts.empty()) {
    mapkeep::io::ReadReport report;
    auto scan = mapkeep::io::internal::ParseKittiBinImpl(
        reinterpret_cast<const uint8_t*>(parts[0].data()), parts[0].size(), "fuzz.bin", &report, mapkeep::io::internal::DecodeOptions{});
    if (scan.ok() && !scan->Validate().empty()) __builtin_trap();
  }
  if (parts.size() > 1) {
    const std::string p = TempPath("f.label");
    mapkeep::fuzz::WriteFile(p, parts[1]);
    auto labels = mapkeep::io::ReadLabelFile(p, 0);
    (void)labels;
  }
  if (parts.size() > 2) {
    const std::string p = TempPath("poses.txt");
    mapkeep::fuzz::WriteFile(p, parts[2]);
    auto poses = mapkeep::io::ReadKittiPoses(p);
    if (poses.ok())
      for (const auto& T : *poses)
        if (!T.matrix().allFinite()) __builtin_trap();
  }
  return 0;
}
