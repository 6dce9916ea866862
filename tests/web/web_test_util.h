#pragma once
// Helpers for the end-to-end web and first-run tests: shell commands, a mapkeepd child process,
// a small simulated site, and headless Chromium.

#include <sys/types.h>

#include <string>

namespace mapkeep::webtest {

struct Run {
  int code = -1;
  std::string out;  // stdout (stderr too when merged)
};

/// Runs `cmd` with /bin/sh; stdout captured (stderr appended when merge_stderr).
Run Sh(const std::string& cmd, bool merge_stderr = false);

/// A mapkeepd child started with `--config config_path`; its "mapkeepd ready" line parsed.
class Daemon {
 public:
  Daemon(const std::string& binary, const std::string& config_path, const std::string& cwd = "");
  ~Daemon();  // SIGTERM, then waits
  bool ok() const { return !frontend.empty(); }
  int Stop();  // exit status (0 = clean), idempotent
  std::string frontend, events, http;

 private:
  pid_t pid_ = -1;
  int status_ = -1;
};

/// The Chromium binary, "" when not installed.
std::string FindChromium();

/// The `mapkeep` and `mapkeepd` binaries of this build.
std::string Cli();
std::string DaemonBinary();

/// `mapkeep simulate` of a small block site (2 epochs of 6 scans, 16 beams) into dir.
Run SimulateSmallSite(const std::string& dir);

}  // namespace mapkeep::webtest
