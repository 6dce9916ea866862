// The remote CLI against a real mapkeepd (both binaries, map store backend): keygen, create-map,
// upload (progress, job id), job --follow, jobs, versions, show, export (streamed), stats —
// every command with --json.
#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/common/test_support.h"
#include "tests/daemon/daemon_test_util.h"

namespace mapkeep::daemon {
namespace {

using nlohmann::json;

struct Run {
  int code = -1;
  std::string out;
};

Run Sh(const std::string& cmd) {
  Run r;
  FILE* p = popen((cmd + " 2>/dev/null").c_str(), "r");
  if (!p) return r;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) r.out.append(buf, n);
  int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

json J(const Run& r) {
  auto j = json::parse(r.out, nullptr, false);
  return j.is_discarded() ? json() : j;
}

TEST(RemoteCli, UploadFollowVersionsExportStatsThroughMapkeepd) {
  const std::string cli = testing::BinaryDir() + "/client/mapkeep";
  const std::string daemon_bin = testing::BinaryDir() + "/daemon/mapkeepd";
  if (!std::filesystem::exists(cli) || !std::filesystem::exists(daemon_bin)) GTEST_SKIP() << "binaries not built";
  testing::TempDir tmp;
  std::string cfg = tmp.File("mapkeepd.json");
  std::ofstream(cfg) << json{{"store", tmp.File("store")},
                             {"endpoints", {{"frontend", "tcp://127.0.0.1:0"}, {"events", "tcp://127.0.0.1:0"}}},
                             {"workers", 1},
                             {"limits", {{"min_free_disk_bytes", 0}, {"chunk_bytes", 65536}}},
                             {"pipeline", {{"runner", "as_is"}}},
                             {"log", {{"level", "warn"}}}}.dump();
  int out[2];
  ASSERT_EQ(pipe(out), 0);
  pid_t pid = fork();
  if (pid == 0) {
    dup2(out[1], 1);
    close(out[0]);
    close(out[1]);
    execl(daemon_bin.c_str(), daemon_bin.c_str(), "--config", cfg.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  close(out[1]);
  FILE* f = fdopen(out[0], "r");
  char line[512] = {0};
  ASSERT_NE(fgets(line, sizeof line, f), nullptr);
  std::string s(line);
  std::string ep = s.substr(s.find("frontend=") + 9, s.find(" events=") - s.find("frontend=") - 9);
  const std::string base = cli + " --server " + ep + " ";

  auto keys = Sh(cli + " keygen --out " + tmp.File("robot") + " --json");
  EXPECT_EQ(keys.code, 0);
  EXPECT_EQ(J(keys)["public_key"].get<std::string>().size(), 40u);
  EXPECT_TRUE(std::filesystem::exists(tmp.File("robot.key")));

  EXPECT_EQ(Sh(base + "create-map site --json").code, 0);
  std::string dir = testutil::MakeSessionDir(tmp.path(), "sess", 3, 2000, 3);
  auto up = Sh(base + "upload --map site " + dir + " --json");
  ASSERT_EQ(up.code, 0) << up.out;
  int64_t job = J(up)["job_id"].get<int64_t>();
  auto follow = Sh(base + "job " + std::to_string(job) + " --follow --json");
  EXPECT_EQ(follow.code, 0) << follow.out;
  EXPECT_EQ(J(follow)["state"], "succeeded") << follow.out;
  auto jobs = Sh(base + "jobs --json");
  EXPECT_EQ(J(jobs)["jobs"].size(), 1u) << jobs.out;
  auto human = Sh(base + "jobs");
  EXPECT_NE(human.out.find("succeeded"), std::string::npos) << human.out;
  auto versions = Sh(base + "versions site --json");
  EXPECT_EQ(J(versions)["versions"].size(), 1u) << versions.out;
  auto show = Sh(base + "show site --json");
  EXPECT_EQ(J(show)["version"], 1) << show.out;
  auto ex = Sh(base + "export site --out " + tmp.File("v1.ply") + " --json");
  EXPECT_EQ(ex.code, 0) << ex.out;
  EXPECT_EQ(J(ex)["points"], 6000) << ex.out;
  EXPECT_GT(std::filesystem::file_size(tmp.File("v1.ply")), 6000u * 12);
  auto stats = Sh(base + "stats --json");
  EXPECT_EQ(J(stats)["jobs"]["succeeded"], 1) << stats.out;
  // Uploading the same session again gives the same job (idempotent).
  auto again = Sh(base + "upload --map site " + dir + " --json");
  EXPECT_EQ(J(again)["job_id"], job);
  // A refusal is a clear error with a non-zero exit.
  auto bad = Sh(base + "upload --map nosuchmap " + dir + " --json");
  EXPECT_NE(bad.code, 0);
  EXPECT_NE(bad.out.find("NOT_FOUND"), std::string::npos) << bad.out;

  kill(pid, SIGTERM);
  int status = 0;
  waitpid(pid, &status, 0);
  fclose(f);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
}

}  // namespace
}  // namespace mapkeep::daemon
