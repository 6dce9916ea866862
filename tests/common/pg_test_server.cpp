#include "tests/common/pg_test_server.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>

namespace mapkeep::testing {
namespace {

namespace fs = std::filesystem;

constexpr const char* kTestUser = "mapkeep-test";

std::string FindBinDir() {
  if (const char* e = std::getenv("MAPKEEP_PG_BIN"); e && *e) {
    return fs::exists(std::string(e) + "/initdb") ? std::string(e) : std::string();
  }
  std::string best;
  int best_major = -1;
  std::error_code ec;
  for (const auto& d : fs::directory_iterator("/usr/lib/postgresql", ec)) {
    const std::string name = d.path().filename().string();
    const int major = std::atoi(name.c_str());
    if (major > best_major && fs::exists(d.path() / "bin" / "initdb") &&
        fs::exists(d.path() / "bin" / "pg_ctl")) {
      best_major = major;
      best = (d.path() / "bin").string();
    }
  }
  return best;
}

std::string Quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

int Run(const std::string& cmd) {
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

std::string Tail(const std::string& path, size_t n = 2000) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  std::string s = ss.str();
  return s.size() > n ? s.substr(s.size() - n) : s;
}

int FreeLoopbackPort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return 0;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof(a);
  int port = 0;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0 &&
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0) {
    port = ntohs(a.sin_port);
  }
  ::close(fd);
  return port;
}

}  // namespace

bool HavePostgresBinaries() { return !FindBinDir().empty(); }

std::unique_ptr<PgTestServer> PgTestServer::Start(std::string* why, const PgTestOptions& options) {
  std::unique_ptr<PgTestServer> s(new PgTestServer());
  s->bin_ = FindBinDir();
  if (s->bin_.empty()) {
    *why =
        "no PostgreSQL binaries (initdb, pg_ctl) in /usr/lib/postgresql/*/bin or $MAPKEEP_PG_BIN: "
        "install the `postgresql` package (scripts/setup does)";
    return nullptr;
  }
  std::string tmpl = (fs::temp_directory_path() / "mapkeep-pg-XXXXXX").string();
  if (::mkdtemp(tmpl.data()) == nullptr) {
    *why = "mkdtemp failed";
    return nullptr;
  }
  s->dir_ = tmpl;
  std::string prefix;
  if (::geteuid() == 0) {
    // PostgreSQL refuses to run as root: an unprivileged system user owns the cluster.
    if (Run(std::string("id -u ") + kTestUser + " >/dev/null 2>&1") != 0 &&
        Run(std::string("useradd --system --no-create-home --shell /usr/sbin/nologin ") +
            kTestUser + " >/dev/null 2>&1") != 0 &&
        Run(std::string("id -u ") + kTestUser + " >/dev/null 2>&1") != 0) {
      *why = std::string("running as root and cannot create the unprivileged user ") + kTestUser;
      return nullptr;
    }
    s->as_user_ = kTestUser;
    if (Run("chown " + std::string(kTestUser) + " " + Quote(s->dir_)) != 0) {
      *why = "chown of " + s->dir_ + " failed";
      return nullptr;
    }
    prefix = std::string("runuser -u ") + kTestUser + " -- ";
  }
  const std::string data = s->dir_ + "/data", log = s->dir_ + "/server.log";
  if (Run(prefix + Quote(s->bin_ + "/initdb") + " -D " + Quote(data) +
          " -A trust -U postgres -E UTF8 --locale=C --no-sync >" + Quote(s->dir_ + "/initdb.log") +
          " 2>&1") != 0) {
    *why = "initdb failed: " + Tail(s->dir_ + "/initdb.log");
    return nullptr;
  }
  for (int attempt = 0; attempt < 5; ++attempt) {
    s->port_ = FreeLoopbackPort();
    std::string opts = "-p " + std::to_string(s->port_) + " -k " + s->dir_ +
                       " -c listen_addresses=127.0.0.1 -c max_connections=" +
                       std::to_string(options.max_connections);
    if (!options.fsync) opts += " -c fsync=off -c full_page_writes=off";
    if (Run(prefix + Quote(s->bin_ + "/pg_ctl") + " -D " + Quote(data) + " -l " + Quote(log) +
            " -w -t 60 -o " + Quote(opts) + " start >/dev/null 2>&1") == 0) {
      s->start_options_ = opts;
      s->StartWatchdog(prefix);
      return s;
    }
  }
  *why = "pg_ctl start failed: " + Tail(log);
  return nullptr;
}

// A test process that crashes (or is killed) never runs the destructor: a watchdog process,
// reading a close-on-exec pipe whose only writer is this process, sees end-of-file when the
// process is gone and then stops the server and removes its directory.
void PgTestServer::StartWatchdog(const std::string& prefix) {
  int p[2];
  if (pipe2(p, O_CLOEXEC) != 0) return;
  const std::string script = "while read -r _; do :; done; " + prefix + Quote(bin_ + "/pg_ctl") + " -D " +
                             Quote(dir_ + "/data") + " -m immediate -w stop >/dev/null 2>&1; rm -rf " +
                             Quote(dir_);
  const pid_t pid = fork();
  if (pid == 0) {
    dup2(p[0], 0);  // dup2 clears close-on-exec on the copy
    const int devnull = open("/dev/null", O_WRONLY);
    if (devnull >= 0) {  // not the test's stdout/stderr: a runner waiting on them must not wait for us
      dup2(devnull, 1);
      dup2(devnull, 2);
    }
    execl("/bin/sh", "sh", "-c", script.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  close(p[0]);
  if (pid < 0) {
    close(p[1]);
    return;
  }
  watchdog_pid_ = pid;
  watchdog_fd_ = p[1];
}

PgTestServer::~PgTestServer() {
  if (watchdog_fd_ >= 0) {
    close(watchdog_fd_);  // the watchdog stops the server and removes the directory
    int status = 0;
    waitpid(watchdog_pid_, &status, 0);
    return;
  }
  if (port_ != 0) {
    const std::string prefix = as_user_.empty() ? "" : "runuser -u " + as_user_ + " -- ";
    (void)Run(prefix + Quote(bin_ + "/pg_ctl") + " -D " + Quote(dir_ + "/data") +
              " -m immediate -w stop >/dev/null 2>&1");
  }
  std::error_code ec;
  if (!dir_.empty()) fs::remove_all(dir_, ec);
}

std::string PgTestServer::Conninfo(const std::string& db) const {
  return "host=127.0.0.1 port=" + std::to_string(port_) + " user=postgres dbname=" + db +
         " connect_timeout=10";
}

std::string PgTestServer::CreateDatabase(const std::string& name, std::string* why) {
  for (char c : name) {
    if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_')) {
      *why = "bad database name '" + name + "'";
      return "";
    }
  }
  const std::string out = dir_ + "/psql.log";
  if (Run(Quote(bin_ + "/psql") + " -X -q " + Quote(Conninfo()) + " -c " +
          Quote("CREATE DATABASE " + name) + " >" + Quote(out) + " 2>&1") != 0) {
    *why = "CREATE DATABASE " + name + " failed: " + Tail(out);
    return "";
  }
  return Conninfo(name);
}

std::string PgTestServer::FreshDatabase(std::string* why) {
  std::string name = "t";
  name.append(std::to_string(::getpid())).append("_").append(std::to_string(++next_db_));
  return CreateDatabase(name, why);
}

bool PgTestServer::Restart(std::string* why) {
  const std::string prefix = as_user_.empty() ? "" : "runuser -u " + as_user_ + " -- ";
  const std::string data = dir_ + "/data", log = dir_ + "/server.log";
  if (Run(prefix + Quote(bin_ + "/pg_ctl") + " -D " + Quote(data) +
          " -m fast -w -t 60 stop >/dev/null 2>&1") != 0 ||
      Run(prefix + Quote(bin_ + "/pg_ctl") + " -D " + Quote(data) + " -l " + Quote(log) +
          " -w -t 60 -o " + Quote(start_options_) + " start >/dev/null 2>&1") != 0) {
    *why = "pg_ctl restart failed: " + Tail(log);
    return false;
  }
  return true;
}

std::string PgTestServer::Query(const std::string& conninfo, const std::string& sql,
                                std::string* why) {
  const std::string out = dir_ + "/query.out";
  if (Run(Quote(bin_ + "/psql") + " -X -q -At " + Quote(conninfo) + " -c " + Quote(sql) + " >" +
          Quote(out) + " 2>&1") != 0) {
    *why = "psql failed: " + Tail(out);
    return "";
  }
  std::string s = Tail(out, 1 << 20);
  while (!s.empty() && s.back() == '\n') s.pop_back();
  return s;
}

PgTestServer* SharedPgServer(std::string* why) {
  static std::mutex mu;
  static std::unique_ptr<PgTestServer> server;
  static std::string failure;
  static bool tried = false;
  std::lock_guard lock(mu);
  if (!tried) {
    tried = true;
    server = PgTestServer::Start(&failure);
  }
  if (!server) *why = failure;
  return server.get();
}

}  // namespace mapkeep::testing
