// The mapkeep CLI as a user runs it: exit codes, --json documents, clear errors.

#include <sys/wait.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "core/common/transform.h"
#include "core/io/session.h"
#include "tests/common/test_support.h"

namespace mapkeep {
namespace {

using RunResult = testing::CliRun;
RunResult RunCli(const std::string& args) { return testing::RunMapkeep(args, /*merge_stderr=*/false); }

TEST(Cli, InfoOnRealFileAsJson) {
  const RunResult r = RunCli("info --json " + testing::DataPath("real/velodyne_pair/target.pcd"));
  ASSERT_EQ(r.code, 0) << r.out;
  const auto j = nlohmann::json::parse(r.out, nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << r.out;
  EXPECT_EQ(j.value("points", 0), 69088);
}

TEST(Cli, MissingFileIsAClearErrorNotACrash) {
  const RunResult r = RunCli("info --json /nonexistent/cloud.pcd");
  EXPECT_NE(r.code, 0);
  const auto j = nlohmann::json::parse(r.out, nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << r.out;
  ASSERT_TRUE(j.contains("error"));
  EXPECT_NE(j["error"]["message"].get<std::string>().find("/nonexistent/cloud.pcd"), std::string::npos);
  EXPECT_NE(RunCli("no-such-command").code, 0);
}

TEST(Cli, SimulateWritesReadableSessions) {
  testing::TempDir dir;
  const RunResult r = RunCli("simulate --preset block --seed 3 --epochs 2 --scans 6 --surface-spacing 0.5 --json --out " +
                          dir.path());
  ASSERT_EQ(r.code, 0) << r.out;
  const auto j = nlohmann::json::parse(r.out, nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << r.out;
  for (const char* epoch : {"epoch_00", "epoch_01"}) {
    auto s = io::OpenSession(dir.path() + "/" + epoch);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    EXPECT_EQ(s->num_scans(), 6u);
    EXPECT_TRUE(std::filesystem::exists(dir.path() + "/" + epoch + "/gt/T_map_session.txt"));
  }
  const RunResult info = RunCli("info --json " + dir.path() + "/epoch_01");
  ASSERT_EQ(info.code, 0) << info.out;
  const auto ij = nlohmann::json::parse(info.out, nullptr, false);
  ASSERT_FALSE(ij.is_discarded());
  EXPECT_EQ(ij.value("scans", 0), 6);
}

// align --map accepts a session directory (its accumulated scans, its frame = the map frame):
// epoch 1 placed in epoch 0's frame from the true relative pose moved 0.5 m / 2 deg.
TEST(Cli, AlignTakesASessionDirectoryAsTheMap) {
  testing::TempDir dir;
  ASSERT_EQ(RunCli("simulate --preset block --seed 3 --epochs 2 --scans 6 --surface-spacing 0.5 --json --out " +
                   dir.path()).code, 0);
  auto read_gt = [&](const char* epoch) {
    std::ifstream f(dir.path() + "/" + epoch + "/gt/T_map_session.txt");
    Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) f >> m(r, c);
    Isometry3d T;
    T.matrix() = m;
    return T;
  };
  const Isometry3d truth = read_gt("epoch_00").inverse() * read_gt("epoch_01");
  Isometry3d guess = truth;
  guess.translation() += Eigen::Vector3d(0.5, 0.0, 0.0);
  guess.linear() = Eigen::AngleAxisd(2.0 * M_PI / 180.0, Eigen::Vector3d::UnitZ()).toRotationMatrix() * guess.linear();
  std::string g;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) g += std::to_string(guess.matrix()(r, c)) + " ";
  const RunResult r = RunCli("align --json --map " + dir.path() + "/epoch_00 --session " + dir.path() +
                             "/epoch_01 --guess \"" + g + "\"");
  const auto j = nlohmann::json::parse(r.out, nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << r.out;
  ASSERT_TRUE(j.value("accepted", false)) << r.out;
  const auto v = j["T_map_session"].get<std::vector<double>>();
  ASSERT_EQ(v.size(), 16u);
  Isometry3d T;
  for (int k = 0; k < 16; ++k) T.matrix()(k / 4, k % 4) = v[k];
  EXPECT_LT(TranslationError(T, truth), 0.1);
  EXPECT_LT(RotationErrorDeg(T, truth), 0.3);
  EXPECT_GT(j["points"].value("map", 0), 10000);
}

TEST(Cli, SimulateNoGuessDropsTheInitialGuessAfterTheFirstEpoch) {
  testing::TempDir dir;
  const RunResult r = RunCli("simulate --preset block --seed 3 --epochs 2 --scans 3 --surface-spacing 1.0 --no-guess --json --out " +
                             dir.path());
  ASSERT_EQ(r.code, 0) << r.out;
  auto s0 = io::OpenSession(dir.path() + "/epoch_00");
  auto s1 = io::OpenSession(dir.path() + "/epoch_01");
  ASSERT_TRUE(s0.ok() && s1.ok());
  EXPECT_TRUE(s0->meta.initial_guess.has_value());
  EXPECT_FALSE(s1->meta.initial_guess.has_value());
}

TEST(Cli, SimulateTownWithASensorModelAndEvaluateADeltaMap) {
  testing::TempDir dir;
  const RunResult r = RunCli("simulate --preset town --seed 2 --epochs 2 --scans 3 --scan-spacing 4 --sensor vlp32c "
                             "--surface-spacing 1.0 --json --out " + dir.path());
  ASSERT_EQ(r.code, 0) << r.out;
  const auto j = nlohmann::json::parse(r.out, nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << r.out;
  EXPECT_EQ(j.value("preset", ""), "town");
  // The true added surface as a delta map: every delta point is a true change (precision 1)
  // and every added sample the session could observe is found (recall 1).
  const std::string gt = dir.path() + "/epoch_01/gt/";
  const RunResult e = RunCli("evaluate --json --changes " + dir.path() + "/epoch_01 --map " + gt +
                             "static_map.ply --delta " + gt + "added_surface.ply");
  ASSERT_EQ(e.code, 0) << e.out;
  const auto ej = nlohmann::json::parse(e.out, nullptr, false);
  ASSERT_FALSE(ej.is_discarded()) << e.out;
  ASSERT_TRUE(ej.contains("delta")) << e.out;
  EXPECT_GT(ej["delta"].value("points", 0), 0);
  EXPECT_DOUBLE_EQ(ej["delta"].value("precision", 0.0), 1.0);
  EXPECT_DOUBLE_EQ(ej["delta"].value("recall_added", 0.0), 1.0);
  EXPECT_LT(ej["delta"].value("recall_removed", 1.0), 0.5);  // nothing removed was reported
  // An unknown sensor model is a clear error naming the option.
  const std::string cmd = testing::BinaryDir() + "/client/mapkeep simulate --preset town --sensor hdl32 --out " +
                          dir.path() + "/bad 2>&1";
  FILE* p = popen(cmd.c_str(), "r");
  ASSERT_NE(p, nullptr);
  std::string err;
  std::array<char, 512> buf;
  size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), p)) > 0) err.append(buf.data(), n);
  EXPECT_NE(pclose(p), 0);
  EXPECT_NE(err.find("--sensor: unknown sensor model 'hdl32'"), std::string::npos) << err;
}

}  // namespace
}  // namespace mapkeep

namespace mapkeep {
namespace {

// The README's demo end to end: mapkeepd on an embedded store, three simulated epochs uploaded
// through the protocol, the pipeline runner committing one version per epoch, evaluation
// against ground truth. Properties checked: every job succeeded, three versions, a session
// never erases what it did not see (unobserved_kept close to 1), removed structure mostly gone.
TEST(Cli, DemoRunsTheWholeSystem) {
  testing::TempDir dir;
  const RunResult r = RunCli("demo --json --keep " + dir.path() + "/demo");
  ASSERT_EQ(r.code, 0) << r.out;
  const auto j = nlohmann::json::parse(r.out, nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << r.out;
  EXPECT_TRUE(j.value("ok", false));
  ASSERT_TRUE(j.contains("jobs"));
  ASSERT_EQ(j["jobs"].size(), 3u);
  for (const auto& job : j["jobs"]) {
    EXPECT_EQ(job.value("state", std::string()), "succeeded") << job.dump();
    // Every pipeline commit stores the persistence history the next session reads.
    ASSERT_TRUE(job.contains("result")) << job.dump();
    EXPECT_GT(job["result"].value("history_cells", 0), 0) << job.dump();
  }
  EXPECT_TRUE(j["jobs"][0]["result"].value("first_version", false)) << j["jobs"][0].dump();
  ASSERT_TRUE(j.contains("evaluation"));
  ASSERT_EQ(j["evaluation"].size(), 3u);
  for (size_t k = 1; k < 3; ++k) {
    const auto& c = j["evaluation"][k]["changes"];
    ASSERT_TRUE(c.contains("unobserved_kept")) << c.dump();
    EXPECT_GT(c["unobserved_kept"].get<double>(), 0.9);
    EXPECT_LT(c["removed_residue"].get<double>(), 0.2);
  }
  EXPECT_TRUE(std::filesystem::exists(dir.path() + "/demo/renders"));
}

}  // namespace
}  // namespace mapkeep
