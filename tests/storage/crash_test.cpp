// The kill -9 test: a forked child commits versions in a loop and reports each acknowledged
// version (number + content checksum) on a pipe; the parent SIGKILLs it at a random moment,
// then reopens the store and checks: fsck is clean, every acknowledged version is readable and
// bit-identical, and every visible version is whole (equal to its independently recomputed
// content — no partial version).

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <map>
#include <random>
#include <sstream>
#include <thread>

#include "storage/hash.h"
#include "storage/map_store.h"
#include "tests/common/test_support.h"

namespace mapkeep::storage {
namespace {

constexpr double kTile = 10.0;
constexpr int kTiles = 16;  // 4 x 4

TileKey KeyOf(int k) { return {k % 4, k / 4}; }

// Tiles changed by version v (version 1 creates all).
std::vector<int> ChangedBy(uint32_t v) {
  if (v == 1) {
    std::vector<int> all(kTiles);
    for (int k = 0; k < kTiles; ++k) all[k] = k;
    return all;
  }
  std::vector<int> ks = {static_cast<int>(v % kTiles), static_cast<int>((v * 5 + 3) % kTiles)};
  if (ks[0] == ks[1]) ks.pop_back();
  std::sort(ks.begin(), ks.end());
  return ks;
}

PointCloud Gen(int k, uint32_t v) {
  std::mt19937 rng(static_cast<uint32_t>(k) * 100003u + v);
  std::uniform_real_distribution<float> u(0.0f, 9.99f);
  const TileKey key = KeyOf(k);
  PointCloud c(400 + rng() % 200);
  c.AddFields(static_cast<FieldMask>(Field::kIntensity));
  for (size_t i = 0; i < c.size(); ++i) {
    c.points[i] = {static_cast<float>(key.ix * kTile) + u(rng),
                   static_cast<float>(key.iy * kTile) + u(rng), u(rng)};
    c.intensity[i] = u(rng);
  }
  return c;
}

// The content of version v, in ReadVersion order (tile key order, stored point order).
uint64_t ExpectedHash(uint32_t v) {
  std::map<TileKey, uint32_t> last;
  for (uint32_t u = 1; u <= v; ++u) {
    for (int k : ChangedBy(u)) last[KeyOf(k)] = u;
  }
  std::vector<float> xyz;
  for (const auto& [key, u] : last) {
    const int k = key.iy * 4 + key.ix;
    PointCloud c = Gen(k, u);
    for (const auto& p : c.points) xyz.insert(xyz.end(), {p.x(), p.y(), p.z()});
  }
  return Hash64(xyz.data(), xyz.size() * sizeof(float));
}

uint64_t CloudHash(const PointCloud& c) {
  std::vector<float> xyz;
  for (const auto& p : c.points) xyz.insert(xyz.end(), {p.x(), p.y(), p.z()});
  return Hash64(xyz.data(), xyz.size() * sizeof(float));
}

[[noreturn]] void ChildLoop(const std::string& dir, int fd) {
  StoreOptions opt;
  opt.read_threads = 1;
  auto store = MapStore::Open(dir, opt);
  if (!store.ok()) _exit(3);
  if (!(*store)->GetMap("m").ok() && !(*store)->CreateMap("m", kTile).ok()) _exit(4);
  for (int i = 0; i < 100000; ++i) {
    auto head = (*store)->Head("m");
    if (!head.ok()) _exit(5);
    const uint32_t v = *head + 1;
    VersionUpdate u;
    for (int k : ChangedBy(v)) u.tiles[KeyOf(k)] = Gen(k, v);
    u.delta_added = Gen(ChangedBy(v)[0], v);
    u.meta.message = "crash-test " + std::to_string(v);
    auto r = (*store)->CommitVersion("m", *head, u);
    if (!r.ok() || r->version != v) _exit(6);
    // Acknowledged: report it.
    char line[64];
    const int n = std::snprintf(line, sizeof(line), "%u %016llx\n", v,
                                static_cast<unsigned long long>(ExpectedHash(v)));
    if (write(fd, line, static_cast<size_t>(n)) != n) _exit(7);
  }
  _exit(0);
}

TEST(CrashTest, KillNineDuringCommitsNeverLosesAnAcknowledgedVersion) {
  mapkeep::testing::TempDir tmp;
  const std::string dir = tmp.path() + "/store";
  std::mt19937 rng(12345);
  std::map<uint32_t, uint64_t> acknowledged;
  const auto start = std::chrono::steady_clock::now();
  int iterations = 0;
  // The kill comes at a random moment of a window that widens while children are too slow to
  // acknowledge anything before it (sanitizer builds, a loaded machine).
  uint32_t window_us = 300000;
  for (; iterations < 40; ++iterations) {
    if (std::chrono::steady_clock::now() - start > std::chrono::seconds(acknowledged.size() > 10 ? 15 : 90)) break;
    int fds[2];
    ASSERT_EQ(pipe(fds), 0);
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      close(fds[0]);
      ChildLoop(dir, fds[1]);
    }
    close(fds[1]);
    // Kill at a random moment: from right after start-up to mid-stream.
    std::this_thread::sleep_for(std::chrono::microseconds(5000 + rng() % window_us));
    kill(pid, SIGKILL);
    int status = 0;
    waitpid(pid, &status, 0);
    ASSERT_TRUE(WIFSIGNALED(status)) << "child exited on its own with " << WEXITSTATUS(status);
    std::string text;
    char buf[4096];
    ssize_t n;
    while ((n = read(fds[0], buf, sizeof(buf))) > 0) text.append(buf, static_cast<size_t>(n));
    close(fds[0]);
    std::istringstream in(text);
    std::string line;
    size_t acked_now = 0;
    while (std::getline(in, line)) {
      if (in.eof() && !text.empty() && text.back() != '\n') break;  // torn last line
      unsigned v = 0;
      unsigned long long h = 0;
      if (std::sscanf(line.c_str(), "%u %llx", &v, &h) == 2) {
        acknowledged[v] = h;
        ++acked_now;
      }
    }
    if (acked_now == 0 && window_us < 4000000) window_us *= 2;

    // Recovery checks.
    auto store = MapStore::Open(dir);
    ASSERT_TRUE(store.ok()) << store.status().ToString();
    auto fsck = (*store)->Fsck();
    ASSERT_TRUE(fsck.ok()) << fsck.status().ToString();
    ASSERT_TRUE(fsck->ok()) << "iteration " << iterations << ": " << fsck->errors.front();
    if (!(*store)->GetMap("m").ok()) continue;  // killed before the map existed
    auto head = (*store)->Head("m");
    ASSERT_TRUE(head.ok());
    for (const auto& [v, h] : acknowledged) {
      ASSERT_LE(v, *head) << "acknowledged version " << v << " lost (head " << *head << ")";
      auto c = (*store)->ReadVersion("m", v);
      ASSERT_TRUE(c.ok()) << "version " << v << ": " << c.status().ToString();
      ASSERT_EQ(CloudHash(*c), h) << "acknowledged version " << v << " is not bit-identical";
    }
    // Every visible version (acknowledged or not) is whole; check the newest few.
    for (uint32_t v = *head > 3 ? *head - 3 : 1; v <= *head; ++v) {
      auto c = (*store)->ReadVersion("m", v);
      ASSERT_TRUE(c.ok()) << c.status().ToString();
      ASSERT_EQ(CloudHash(*c), ExpectedHash(v)) << "version " << v << " is partial";
    }
  }
  // Orphans from killed commits are only ever unreferenced blobs: gc reclaims them.
  auto store = MapStore::Open(dir);
  ASSERT_TRUE(store.ok());
  auto g = (*store)->Gc(0);
  ASSERT_TRUE(g.ok());
  auto f = (*store)->Fsck();
  EXPECT_TRUE(f->ok());
  EXPECT_TRUE(f->orphan_blobs.empty());
  EXPECT_GT(acknowledged.size(), 10u) << "the child barely committed anything";
  std::printf("crash test: %d kills, %zu acknowledged versions, head %u, %llu orphans reclaimed\n",
              iterations, acknowledged.size(), *(*store)->Head("m"),
              static_cast<unsigned long long>(g->blobs_removed));
}

}  // namespace
}  // namespace mapkeep::storage
