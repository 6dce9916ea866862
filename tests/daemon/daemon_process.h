#pragma once
// DaemonProcess: the built mapkeepd binary as a child process of a test (kill -9 tests, the
// multi-node test, multinode_bench).

#include <sys/types.h>

#include <cstdio>
#include <string>

namespace mapkeep::daemon::testutil {

/// The tests' mapkeepd (build/tests/daemon/mapkeepd_testnode: mapkeepd + the slow runner
/// double, slow_runner.h), or `binary`, run with `--config config_path`; the constructor returns
/// once it printed its "mapkeepd ready frontend=... events=..." line (frontend() is empty when
/// it did not). The destructor kills it (SIGKILL) when still running.
class DaemonProcess {
 public:
  explicit DaemonProcess(const std::string& config_path, const std::string& binary = "");
  ~DaemonProcess();
  DaemonProcess(const DaemonProcess&) = delete;
  DaemonProcess& operator=(const DaemonProcess&) = delete;
  /// Sends `sig` and waits for the process to end (exit_status() then holds its wait status).
  void Kill(int sig);
  const std::string& frontend() const { return frontend_; }
  int exit_status() const { return exit_status_; }
  pid_t pid() const { return pid_; }

 private:
  pid_t pid_ = -1;
  FILE* out_ = nullptr;
  std::string frontend_, events_;
  int exit_status_ = 0;
};

}  // namespace mapkeep::daemon::testutil
