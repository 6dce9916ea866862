#pragma once
// The map-store tests run on both metadata backends (issue 25): SQLite (<dir>/mapkeep.db) and
// PostgreSQL (a private server per test process, tests/common/pg_test_server.h; one fresh
// database per store directory). A TEST_P of a BackendTest fixture opens its stores through
// BackendOptions(dir), which points the store at the current test's backend.

#include <gtest/gtest.h>

#include <string>

#include "storage/map_store.h"

namespace mapkeep::storage {

/// "sqlite" or "postgres": the backend of the running test.
const std::string& CurrentBackend();

/// `o` with the current backend's metadata settings for the store in `dir` (the same database
/// every time for one directory, so re-opening a store finds its metadata).
StoreOptions BackendOptions(const std::string& dir, StoreOptions o = {});

class BackendTest : public ::testing::TestWithParam<std::string> {
 protected:
  /// Sets the current backend; skips (saying why) only when PostgreSQL is not installed.
  void SetUp() override;
};

}  // namespace mapkeep::storage

#define MAPKEEP_INSTANTIATE_BACKENDS(fixture)                                          \
  INSTANTIATE_TEST_SUITE_P(Backends, fixture, ::testing::Values("sqlite", "postgres"), \
                           [](const ::testing::TestParamInfo<std::string>& i) { return i.param; })
