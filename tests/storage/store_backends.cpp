#include "tests/storage/store_backends.h"

#include <map>

#include "tests/common/pg_test_server.h"

namespace mapkeep::storage {
namespace {
std::string g_backend = "sqlite";
std::map<std::string, std::string> g_databases;  // store dir -> conninfo
}  // namespace

const std::string& CurrentBackend() { return g_backend; }

StoreOptions BackendOptions(const std::string& dir, StoreOptions o) {
  if (g_backend != "postgres") return o;
  auto it = g_databases.find(dir);
  if (it == g_databases.end()) {
    std::string why;
    testing::PgTestServer* pg = testing::SharedPgServer(&why);
    std::string conninfo = pg ? pg->FreshDatabase(&why) : "";
    EXPECT_FALSE(conninfo.empty()) << why;
    it = g_databases.emplace(dir, conninfo).first;
  }
  o.postgres_conninfo = it->second;
  o.postgres.node_id = "test-node";
  return o;
}

void BackendTest::SetUp() {
  g_backend = GetParam();
  if (g_backend != "postgres") return;
  if (!testing::HavePostgresBinaries()) {
    GTEST_SKIP()
        << "PostgreSQL is not installed (no initdb/pg_ctl in /usr/lib/postgresql/*/bin): "
           "install the `postgresql` package (scripts/setup does) to run the PostgreSQL variant";
  }
  std::string why;
  ASSERT_NE(testing::SharedPgServer(&why), nullptr) << "could not start PostgreSQL: " << why;
}

}  // namespace mapkeep::storage
