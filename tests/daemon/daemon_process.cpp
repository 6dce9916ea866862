#include "tests/daemon/daemon_process.h"

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/common/test_support.h"

namespace mapkeep::daemon::testutil {

DaemonProcess::DaemonProcess(const std::string& config_path, const std::string& binary) {
  const std::string bin =
      binary.empty() ? testing::BinaryDir() + "/tests/daemon/mapkeepd_testnode" : binary;
  const testing::Spawned sp = testing::SpawnWithConfig(bin, config_path);
  pid_ = sp.pid;
  FILE* f = sp.out;
  if (!f) return;
  char line[512] = {0};
  // The daemon prints one "mapkeepd ready frontend=... events=..." line when serving.
  if (fgets(line, sizeof line, f)) {
    std::string s(line);
    auto a = s.find("frontend="), b = s.find(" events=");
    if (a != std::string::npos && b != std::string::npos) {
      frontend_ = s.substr(a + 9, b - a - 9);
      events_ = s.substr(b + 8);
      while (!events_.empty() && (events_.back() == '\n' || events_.back() == '\r'))
        events_.pop_back();
    }
  }
  out_ = f;
}

DaemonProcess::~DaemonProcess() {
  if (pid_ > 0) Kill(SIGKILL);
  if (out_) fclose(out_);
}

void DaemonProcess::Kill(int sig) {
  if (pid_ <= 0) return;
  kill(pid_, sig);
  int status = 0;
  waitpid(pid_, &status, 0);
  exit_status_ = status;
  pid_ = -1;
}

}  // namespace mapkeep::daemon::testutil
