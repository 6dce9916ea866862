// fuzz_bag_seed_gen KIND DIR: valid seeds from the test bag writer (tests/io/bag_writer.h) for
// the ROS 2 bag targets:
//   mcap  a short drive (Odometry + PointCloud2) chunked with zstd, lz4 and none, and unchunked
//   db3   the same drive as rosbag2 sqlite3 databases of schema versions 1 and 4
//   cdr   one message of each type, prefixed by the selector byte of fuzz_cdr.cpp
// run_fuzzer.sh calls it (when built) after make_seeds.sh.
#include <unistd.h>

#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "tests/io/bag_writer.h"

namespace {

namespace tb = mapkeep::testing::bag;

void Write(const std::string& path, const std::vector<uint8_t>& v) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(v.size()));
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: fuzz_bag_seed_gen mcap|db3|cdr DIR\n");
    return 2;
  }
  const std::string kind = argv[1], dir = argv[2];
  // Small enough for -max_len=65536: 3 clouds of 20 points.
  const auto msgs = tb::MakeDrive(3, 20, 1, nullptr, true);
  if (kind == "mcap") {
    for (const char* comp : {"zstd", "lz4", ""}) {
      tb::McapOptions o;
      o.compression = comp;
      Write(dir + "/drive_" + (*comp ? comp : "none") + ".mcap", tb::WriteMcap(msgs, o));
    }
    tb::McapOptions o;
    o.chunked = false;
    o.summary = false;
    Write(dir + "/drive_unchunked.mcap", tb::WriteMcap(msgs, o));
  } else if (kind == "db3") {
    for (int v : {1, 4}) {
      const std::string path = dir + "/drive_v" + std::to_string(v) + ".db3";
      unlink(path.c_str());
      tb::WriteDb3(path, msgs, v);
    }
  } else if (kind == "cdr") {
    std::vector<std::vector<uint8_t>> m(4);
    for (const auto& x : msgs) {
      if (x.topic == "/points" && m[0].empty()) m[0] = x.data;
      if (x.topic == "/odom" && m[1].empty()) m[1] = x.data;
    }
    m[2] = tb::PoseStamped(5, "map", Eigen::Isometry3d::Identity());
    m[3] = tb::TfMessage({{5, "odom", "base_link", Eigen::Isometry3d::Identity()}});
    for (size_t k = 0; k < 4; ++k) {
      std::vector<uint8_t> seed = {static_cast<uint8_t>(k)};
      seed.insert(seed.end(), m[k].begin(), m[k].end());
      Write(dir + "/msg_" + std::to_string(k) + ".bin", seed);
    }
  } else {
    std::fprintf(stderr, "fuzz_bag_seed_gen: unknown kind %s\n", kind.c_str());
    return 2;
  }
  return 0;
}
