// libFuzzer target: session.json parsing and the session-directory loader. Parts: session.json,
// poses.txt, times.txt, one scan (.bin), its labels; written into a fresh directory, then
// OpenSession + LoadScan + AccumulateSession.
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>

#include "core/io/session.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto parts = mapkeep::fuzz::SplitParts(data, size, 5);
  if (parts.empty()) return 0;
  // session.json alone, from memory.
  auto meta = mapkeep::io::ParseSessionJson(parts[0], "session.json");
  (void)meta;
  static const std::string dir = [] {
    char tmpl[] = "/tmp/mapkeep_fuzz_session_XXXXXX";
    const char* d = mkdtemp(tmpl);
    return std::string(d ? d : "/tmp/mapkeep_fuzz_session");
  }();
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::remove_all(dir, ec);
  fs::create_directories(dir + "/scans", ec);
  fs::create_directories(dir + "/labels", ec);
  mapkeep::fuzz::WriteFile(dir + "/session.json", parts[0]);
  mapkeep::fuzz::WriteFile(dir + "/poses.txt", parts.size() > 1 ? parts[1] : "");
  if (parts.size() > 2) mapkeep::fuzz::WriteFile(dir + "/times.txt", parts[2]);
  mapkeep::fuzz::WriteFile(dir + "/scans/000000.bin", parts.size() > 3 ? parts[3] : "");
  if (parts.size() > 4) mapkeep::fuzz::WriteFile(dir + "/labels/000000.label", parts[4]);
  auto session = mapkeep::io::OpenSession(dir);
  if (session.ok()) {
    for (size_t i = 0; i < session->num_scans(); ++i) {
      auto scan = mapkeep::io::LoadScan(*session, i);
      if (scan.ok() && !scan->Validate().empty()) __builtin_trap();
    }
    auto acc = mapkeep::io::AccumulateSession(*session);
    (void)acc;
  }
  return 0;
}
