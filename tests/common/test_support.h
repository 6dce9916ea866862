#pragma once
// Test helpers: a self-deleting temporary directory and paths into tests/data.

#include <string>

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

}  // namespace mapkeep::testing
