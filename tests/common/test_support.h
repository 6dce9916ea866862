#pragma once
// Test helpers: a self-deleting temporary directory, paths into tests/data, box surfaces.

#include <cstdio>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace mapkeep::testing {

/// tests/data/<relative> (the copied real recordings, see tests/data/README.md).
std::string DataPath(const std::string& relative);

/// A fresh directory under $TMPDIR, removed (recursively) on destruction.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::string& path() const { return path_; }
  std::string File(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

/// Appends surface samples of the axis-aligned box [lo, hi] (its four sides and top, no bottom),
/// `step` apart.
void AddBox(std::vector<Eigen::Vector3f>& pts, Eigen::Vector3f lo, Eigen::Vector3f hi, float step);

/// The build directory (to find built executables such as bin `mapkeep`).
std::string BinaryDir();

/// What a command printed and its exit code (-1: did not exit).
struct CliRun {
  int code = -1;
  std::string out;
};
/// Runs the built `mapkeep` with `args` (a shell command line after the program name); `out`
/// holds stdout and, with merge_stderr, stderr too (else stderr is discarded: --json output).
CliRun RunMapkeep(const std::string& args, bool merge_stderr = true);

/// A child running `binary --config config_path` (in `cwd` when not empty) with its stdout on a
/// pipe, from which a daemon's test reads its "ready" line. pid -1 / out null when it failed.
struct Spawned {
  int pid = -1;
  FILE* out = nullptr;
};
Spawned SpawnWithConfig(const std::string& binary, const std::string& config_path, const std::string& cwd = "");

}  // namespace mapkeep::testing
