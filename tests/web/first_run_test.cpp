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

namespace mapkeep::webtest {
namespace {

// The store:NAME[@VERSION] grammar and `update` refuse bad input with errors that say what
// was wrong (no store, no name, an unknown version, a missing map).
TEST(StoreGrammar, BadReferencesAndUpdatesAreClearErrors) {
  if (!fs::exists(Cli())) GTEST_SKIP() << "mapkeep not built";
  testing::TempDir tmp;
  const std::string store = " --store " + tmp.File("store") + " ";
  auto no_store = Sh(Cli() + " render store:site --out " + tmp.File("a.png"), true);
  EXPECT_EQ(no_store.code, 2) << no_store.out;
  EXPECT_NE(no_store.out.find("needs --store DIR or --server"), std::string::npos) << no_store.out;
  auto no_name = Sh(Cli() + store + "render store:@3 --out " + tmp.File("a.png"), true);
  EXPECT_EQ(no_name.code, 2);
  EXPECT_NE(no_name.out.find("no map name"), std::string::npos) << no_name.out;
  auto no_version = Sh(Cli() + store + "render store:site@ --out " + tmp.File("a.png"), true);
  EXPECT_NE(no_version.out.find("nothing after '@'"), std::string::npos) << no_version.out;
  auto no_file = Sh(Cli() + " render " + tmp.File("nothing.ply") + " --out " + tmp.File("a.png"), true);
  EXPECT_NE(no_file.code, 0);
  EXPECT_NE(no_file.out.find("store:NAME[@VERSION]"), std::string::npos) << no_file.out;

  // A tiny map in the store: version 1 and a tag, then store:site@1 / @tag / @9.
  const std::string ply = tmp.File("m.ply");
  {
    std::ofstream out(ply);
    out << "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
           "0 0 0\n1 0 0\n0 1 0\n1 1 1\n";
  }
  ASSERT_EQ(Sh(Cli() + store + "import site " + ply).code, 0);
  ASSERT_EQ(Sh(Cli() + store + "tag site 1 first").code, 0);
  auto render = Sh(Cli() + store + "render store:site@first --out " + tmp.File("t.png"), true);
  EXPECT_EQ(render.code, 0) << render.out;
  EXPECT_TRUE(fs::exists(tmp.File("t.png")));
  auto unknown = Sh(Cli() + store + "render store:site@9 --out " + tmp.File("u.png"), true);
  EXPECT_NE(unknown.code, 0);
  EXPECT_NE(unknown.out.find("store:site@9"), std::string::npos) << unknown.out;
  auto unknown_tag = Sh(Cli() + store + "render store:site@nosuchtag --out " + tmp.File("u.png"), true);
  EXPECT_NE(unknown_tag.out.find("no version or tag 'nosuchtag'"), std::string::npos) << unknown_tag.out;

  auto update_remote = Sh(Cli() + " --server tcp://127.0.0.1:1 update site " + tmp.path(), true);
  EXPECT_EQ(update_remote.code, 2);
  EXPECT_NE(update_remote.out.find("local store: give --store DIR"), std::string::npos) << update_remote.out;
  auto update_missing = Sh(Cli() + store + "update nosuch " + ply, true);
  EXPECT_NE(update_missing.code, 0);
  EXPECT_NE(update_missing.out.find("map 'nosuch' not found"), std::string::npos) << update_missing.out;
  auto update_versioned = Sh(Cli() + store + "update store:site@1 " + ply, true);
  EXPECT_EQ(update_versioned.code, 2);
  EXPECT_NE(update_versioned.out.find("without @VERSION"), std::string::npos) << update_versioned.out;
}

}  // namespace
}  // namespace mapkeep::webtest
