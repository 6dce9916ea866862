// The README's "Operating a fleet" lines, run literally on a fresh machine's view: read from
// README.md (so the README and this test cannot drift), run by bash in an empty directory
// that holds only `build/` (this build) and `deploy/` (the shipped config), with mapkeepd on
// the shipped deploy/mapkeepd.json. They must upload and list versions.
#include <filesystem>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>

#include "tests/common/test_support.h"
#include "tests/web/web_test_util.h"

namespace mapkeep::webtest {
namespace {

namespace fs = std::filesystem;

std::string SourceDir() { return fs::canonical(fs::path(testing::DataPath("")) / ".." / "..").string(); }

// The first ```sh block after the heading "## Operating a fleet".
std::string FleetLines(const std::string& readme) {
  std::ifstream in(readme);
  std::string line, block;
  bool in_section = false, in_block = false;
  while (std::getline(in, line)) {
    if (line.rfind("## ", 0) == 0) in_section = line == "## Operating a fleet";
    if (!in_section) continue;
    if (!in_block && line == "```sh") {
      in_block = true;
      continue;
    }
    if (in_block && line == "```") return block;
    if (in_block) block += line + "\n";
  }
  return "";
}

TEST(FirstRun, TheReadmeServerLinesWorkAsWrittenOnAFreshStore) {
  if (!fs::exists(Cli()) || !fs::exists(DaemonBinary())) GTEST_SKIP() << "mapkeep / mapkeepd not built";
  const std::string lines = FleetLines(SourceDir() + "/README.md");
  ASSERT_FALSE(lines.empty()) << "README.md has no ```sh block under '## Operating a fleet'";
  // The lines the issue names: the shipped config as written, an upload and a listing.
  ASSERT_NE(lines.find("build/daemon/mapkeepd --config deploy/mapkeepd.json &"), std::string::npos) << lines;
  ASSERT_NE(lines.find(" upload --map site "), std::string::npos) << lines;
  ASSERT_NE(lines.find(" versions site"), std::string::npos) << lines;

  testing::TempDir tmp;
  const std::string cwd = tmp.File("fresh");
  fs::create_directories(cwd);
  fs::create_directory_symlink(testing::BinaryDir(), cwd + "/build");
  fs::create_directory_symlink(SourceDir() + "/deploy", cwd + "/deploy");
  // The harness around the lines: stop at the first failure, and stop the backgrounded
  // mapkeepd when they end.
  const std::string script = cwd + "/.readme_lines.sh";
  std::ofstream(script) << "set -e\ntrap 'kill $(jobs -p) 2>/dev/null; wait' EXIT\n" << lines;
  auto r = Sh("cd " + cwd + " && bash " + script, true);
  ASSERT_EQ(r.code, 0) << "the README's lines failed:\n" << lines << "\noutput:\n" << r.out;
  // The shipped config keeps its store in ./mapkeep-store.
  EXPECT_TRUE(fs::exists(cwd + "/mapkeep-store/mapkeep.db")) << r.out;
  // `versions site` listed both uploads as versions by the client's name.
  std::istringstream out(r.out);
  std::string line;
  int version_rows = 0;
  while (std::getline(out, line))
    if ((line.rfind("1 ", 0) == 0 || line.rfind("2 ", 0) == 0) && line.find("robot-01") != std::string::npos) ++version_rows;
  EXPECT_EQ(version_rows, 2) << r.out;
  EXPECT_EQ(r.out.find("REPLACE-WITH"), std::string::npos) << r.out;
}

TEST(FirstRun, TheShippedConfigNeedsNoKeys) {
  if (!fs::exists(DaemonBinary())) GTEST_SKIP() << "mapkeepd not built";
  std::ifstream in(SourceDir() + "/deploy/mapkeepd.json");
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string cfg = ss.str();
  EXPECT_EQ(cfg.find("REPLACE-WITH"), std::string::npos) << "placeholder keys in the shipped config";
  EXPECT_EQ(cfg.find("0.0.0.0"), std::string::npos) << "the shipped config (no keys) must listen on loopback only";
  EXPECT_NE(cfg.find("\"http\""), std::string::npos) << "the shipped config turns the web page on";
}

}  // namespace
}  // namespace mapkeep::webtest
