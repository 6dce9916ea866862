#include "tests/daemon/daemon_process.h"

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tests/common/test_support.h"

namespace mapkeep::daemon::testutil {

DaemonProcess::DaemonProcess(const std::string& config_path, const std::string& binary) {
  const std::string bin =
      binary.empty() ? testing::BinaryDir() + "/tests/daemon/mapkeepd_testnode" : binary;
  int out[2];
  if (pipe(out) != 0) return;
  pid_ = fork();
  if (pid_ == 0) {
    dup2(out[1], 1);
    close(out[0]);
    close(out[1]);
    execl(bin.c_str(), bin.c_str(), "--config", config_path.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  close(out[1]);
  FILE* f = fdopen(out[0], "r");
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
