#include "tests/common/test_support.h"

#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <stdexcept>

namespace mapkeep::testing {

std::string DataPath(const std::string& relative) {
  return std::string(MAPKEEP_TEST_DATA_DIR) + "/" + relative;
}

std::string BinaryDir() { return MAPKEEP_BINARY_DIR; }

CliRun RunMapkeep(const std::string& args, bool merge_stderr) {
  const std::string cmd = BinaryDir() + "/client/mapkeep " + args + (merge_stderr ? " 2>&1" : " 2>/dev/null");
  CliRun r;
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), p)) > 0) r.out.append(buf.data(), n);
  const int status = pclose(p);
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

TempDir::TempDir() {
  namespace fs = std::filesystem;
  std::random_device rd;
  const fs::path base = fs::temp_directory_path();
  for (int attempt = 0; attempt < 100; ++attempt) {
    fs::path p = base / ("mapkeep_test_" + std::to_string(rd()) + std::to_string(attempt));
    std::error_code ec;
    if (fs::create_directory(p, ec)) {
      path_ = p.string();
      return;
    }
  }
  throw std::runtime_error("TempDir: could not create a temporary directory");
}

TempDir::~TempDir() {
  std::error_code ec;
  std::filesystem::remove_all(path_, ec);
}

Spawned SpawnWithConfig(const std::string& binary, const std::string& config_path, const std::string& cwd) {
  Spawned sp;
  int out[2];
  if (pipe(out) != 0) return sp;
  sp.pid = fork();
  if (sp.pid == 0) {
    dup2(out[1], 1);
    close(out[0]);
    close(out[1]);
    if (!cwd.empty() && chdir(cwd.c_str()) != 0) _exit(126);
    execl(binary.c_str(), binary.c_str(), "--config", config_path.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  close(out[1]);
  if (sp.pid < 0) {
    close(out[0]);
    return sp;
  }
  sp.out = fdopen(out[0], "r");
  return sp;
}

void AddBox(std::vector<Eigen::Vector3f>& pts, Eigen::Vector3f lo, Eigen::Vector3f hi, float step) {
  for (float x = lo.x(); x <= hi.x(); x += step)
    for (float z = lo.z(); z <= hi.z(); z += step) {
      pts.emplace_back(x, lo.y(), z);
      pts.emplace_back(x, hi.y(), z);
    }
  for (float y = lo.y(); y <= hi.y(); y += step)
    for (float z = lo.z(); z <= hi.z(); z += step) {
      pts.emplace_back(lo.x(), y, z);
      pts.emplace_back(hi.x(), y, z);
    }
  for (float x = lo.x(); x <= hi.x(); x += step)
    for (float y = lo.y(); y <= hi.y(); y += step) pts.emplace_back(x, y, hi.z());
}

}  // namespace mapkeep::testing
