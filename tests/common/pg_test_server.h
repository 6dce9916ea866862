#pragma once
// PgTestServer: a private PostgreSQL for a test (issue 25): initdb + pg_ctl in a temporary
// directory, listening on a free loopback port (and a Unix socket in that directory only),
// trust authentication, superuser "postgres". PostgreSQL refuses to run as root: when the test
// runs as root, the server runs as the unprivileged system user `mapkeep-test` (created when
// missing) through runuser. Binaries: $MAPKEEP_PG_BIN, else the newest /usr/lib/postgresql/*/bin
// (Debian's `postgresql` package, installed by scripts/setup).
//
// Thread safety: Start/CreateDatabase from one thread; the server itself takes any number of
// connections. The destructor stops the server (immediate) and removes the directory; so does a
// watchdog process when the test process dies without running it (a crash, kill -9).

#include <memory>
#include <string>

namespace mapkeep::testing {

struct PgTestOptions {
  /// fsync=off: the tests never crash the server, only its clients (benchmarks keep fsync on).
  bool fsync = false;
  int max_connections = 100;
};

class PgTestServer {
 public:
  /// nullptr with *why set when no PostgreSQL binaries are installed or the server does not
  /// start (*why then holds its log's tail).
  static std::unique_ptr<PgTestServer> Start(std::string* why, const PgTestOptions& options = {});
  ~PgTestServer();
  PgTestServer(const PgTestServer&) = delete;
  PgTestServer& operator=(const PgTestServer&) = delete;

  int port() const { return port_; }
  const std::string& dir() const { return dir_; }
  /// libpq conninfo of database `db` on this server.
  std::string Conninfo(const std::string& db = "postgres") const;
  /// CREATE DATABASE `name` ([a-z0-9_]); its conninfo, or "" with *why set.
  std::string CreateDatabase(const std::string& name, std::string* why);
  /// A fresh database with a unique name; its conninfo ("" with *why set).
  std::string FreshDatabase(std::string* why);
  /// Stops the server (fast: open connections are closed) and starts it again on the same port;
  /// false with *why set when it does not come back.
  bool Restart(std::string* why);
  /// Runs `sql` with psql on `conninfo`: rows as lines, columns separated by '|' (psql -At);
  /// "" with *why set when psql fails.
  std::string Query(const std::string& conninfo, const std::string& sql, std::string* why);

 private:
  PgTestServer() = default;
  void StartWatchdog(const std::string& prefix);
  std::string bin_, dir_, as_user_, start_options_;
  int port_ = 0;
  int next_db_ = 0;
  int watchdog_fd_ = -1;
  int watchdog_pid_ = -1;
};

/// One server per test process, started on first use; nullptr (with *why) as Start. Stopped at
/// process exit.
PgTestServer* SharedPgServer(std::string* why);

/// True when PostgreSQL binaries are installed (else tests GTEST_SKIP saying so).
bool HavePostgresBinaries();

}  // namespace mapkeep::testing
