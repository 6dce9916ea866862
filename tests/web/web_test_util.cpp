#include "tests/web/web_test_util.h"

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>

#include "tests/common/test_support.h"

namespace mapkeep::webtest {

Run Sh(const std::string& cmd, bool merge_stderr) {
  Run r;
  FILE* p = popen((cmd + (merge_stderr ? " 2>&1" : " 2>/dev/null")).c_str(), "r");
  if (!p) return r;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) r.out.append(buf, n);
  const int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

namespace {
std::string Field(const std::string& line, const std::string& key) {
  const size_t at = line.find(key + "=");
  if (at == std::string::npos) return "";
  const size_t begin = at + key.size() + 1;
  const size_t end = line.find_first_of(" \n", begin);
  return line.substr(begin, end == std::string::npos ? std::string::npos : end - begin);
}
}  // namespace

Daemon::Daemon(const std::string& binary, const std::string& config_path, const std::string& cwd) {
  const testing::Spawned sp = testing::SpawnWithConfig(binary, config_path, cwd);
  pid_ = sp.pid;
  FILE* f = sp.out;
  char line[1024] = {0};
  if (f && fgets(line, sizeof line, f)) {
    const std::string s(line);
    frontend = Field(s, "frontend");
    events = Field(s, "events");
    http = Field(s, "http");
  }
  if (f) fclose(f);  // mapkeepd prints nothing more on stdout
}

int Daemon::Stop() {
  if (pid_ > 0) {
    kill(pid_, SIGTERM);
    waitpid(pid_, &status_, 0);
    pid_ = -1;
  }
  return WIFEXITED(status_) ? WEXITSTATUS(status_) : -1;
}

Daemon::~Daemon() { Stop(); }

std::string FindChromium() {
  for (const char* p : {"/usr/bin/chromium", "/usr/bin/chromium-browser", "/usr/bin/google-chrome"})
    if (std::filesystem::exists(p)) return p;
  return "";
}

std::string Cli() { return testing::BinaryDir() + "/client/mapkeep"; }
std::string DaemonBinary() { return testing::BinaryDir() + "/daemon/mapkeepd"; }

Run SimulateSmallSite(const std::string& dir) {
  return Sh(Cli() + " simulate --preset block --epochs 2 --scans 6 --beams 16 --out " + dir + " -q", true);
}

}  // namespace mapkeep::webtest
