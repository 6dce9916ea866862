// MCAP reader against files of the test writer: every compression, chunked and unchunked, with
// and without the summary; every truncation and a byte flip in each record is an error.

#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include "core/io/mcap.h"

#include <gtest/gtest.h>

#include <cstring>

#include "tests/io/bag_writer.h"

namespace mapkeep::io::mcap {
namespace {

namespace tb = mapkeep::testing::bag;

std::vector<tb::Msg> SmallRecording() {
  std::vector<tb::Msg> msgs;
  for (int i = 0; i < 6; ++i) {
    const int64_t t = 1700000000000000000 + int64_t{i} * 100000000;
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation().x() = i;
    msgs.push_back({"/odom", "nav_msgs/msg/Odometry", t, tb::Odometry(t, "odom", "base_link", T)});
    if (i % 2 == 0) {
      std::vector<Eigen::Vector4f> pts = {{1, 2, 3, 4}, {5, 6, 7, 8}};
      msgs.push_back({"/points", "sensor_msgs/msg/PointCloud2", t + 1,
                      tb::SimpleCloud(t + 1, "base_link", pts, false)});
    }
  }
  return msgs;
}

void ExpectSame(const bag::Bag& b, const std::vector<tb::Msg>& msgs) {
  ASSERT_EQ(b.messages.size(), msgs.size());
  ASSERT_EQ(b.topics.size(), 2u);
  for (size_t i = 0; i < msgs.size(); ++i) {
    EXPECT_EQ(b.topics[b.messages[i].topic].name, msgs[i].topic) << i;
    EXPECT_EQ(b.topics[b.messages[i].topic].type, msgs[i].type) << i;
    EXPECT_EQ(b.messages[i].log_time_ns, msgs[i].log_time_ns) << i;
    EXPECT_EQ(b.messages[i].data, msgs[i].data) << i;
  }
}

TEST(Mcap, Crc32KnownValue) {
  const char* s = "123456789";  // the CRC-32/ISO-HDLC check value
  EXPECT_EQ(Crc32(reinterpret_cast<const uint8_t*>(s), 9), 0xCBF43926u);
}

TEST(Mcap, ReadsEveryCompressionChunkedOrNot) {
  const auto msgs = SmallRecording();
  for (const char* comp : {"zstd", "lz4", ""}) {
    for (bool chunked : {true, false}) {
      for (bool summary : {true, false}) {
        tb::McapOptions o;
        o.compression = comp;
        o.chunked = chunked;
        o.summary = summary;
        o.chunk_messages = 3;
        const auto file = tb::WriteMcap(msgs, o);
        auto b = ParseMcap(file.data(), file.size(), "rec.mcap");
        ASSERT_TRUE(b.ok()) << comp << " " << chunked << " " << summary << ": "
                            << b.status().ToString();
        EXPECT_EQ(b->storage, "mcap");
        ExpectSame(*b, msgs);
      }
    }
  }
  // Without CRCs (0 = not computed) the file reads too.
  tb::McapOptions nocrc;
  nocrc.crc = false;
  const auto file = tb::WriteMcap(msgs, nocrc);
  EXPECT_TRUE(ParseMcap(file.data(), file.size(), "x").ok());
}

TEST(Mcap, EveryTruncationIsAnError) {
  const auto msgs = SmallRecording();
  for (const char* comp : {"zstd", "lz4", ""}) {
    tb::McapOptions o;
    o.compression = comp;
    const auto file = tb::WriteMcap(msgs, o);
    for (size_t len = 0; len < file.size(); ++len) {
      auto b = ParseMcap(file.data(), len, "cut.mcap");
      ASSERT_FALSE(b.ok()) << comp << " cut at " << len;
      EXPECT_EQ(b.status().message().rfind("cut.mcap: ", 0), 0u) << b.status().message();
    }
  }
}

TEST(Mcap, AByteFlipInEachRecordIsAnError) {
  const auto msgs = SmallRecording();
  for (const char* comp : {"zstd", "lz4", ""}) {
    for (bool chunked : {true, false}) {
      tb::McapOptions o;
      o.compression = comp;
      o.chunked = chunked;
      const auto file = tb::WriteMcap(msgs, o);
      const auto recs = tb::McapRecords(file);
      ASSERT_GT(recs.size(), 5u);
      for (const auto& r : recs) {
        // The opcode, a length byte, and bytes at 1/3 and 2/3 of the content.
        for (size_t at : {r.offset, r.offset + 1, r.offset + 9 + (r.length - 9) / 3,
                          r.offset + 9 + 2 * (r.length - 9) / 3}) {
          if (at >= r.offset + r.length) continue;
          auto bad = file;
          bad[at] ^= 0x5A;
          auto b = ParseMcap(bad.data(), bad.size(), "flip.mcap");
          EXPECT_FALSE(b.ok()) << comp << " chunked " << chunked << ": op " << int(r.op)
                               << " flip at " << at;
        }
      }
      // Magic at both ends.
      for (size_t at : {size_t{0}, size_t{4}, file.size() - 1, file.size() - 8}) {
        auto bad = file;
        bad[at] ^= 0x01;
        auto b = ParseMcap(bad.data(), bad.size(), "m");
        ASSERT_FALSE(b.ok());
        EXPECT_NE(b.status().message().find("magic"), std::string::npos) << b.status().message();
      }
    }
  }
}

TEST(Mcap, NamedErrors) {
  const auto msgs = SmallRecording();
  // Unknown compression.
  {
    tb::McapOptions o;
    o.compression = "brotli";
    const auto file = tb::WriteMcap(msgs, o);
    auto b = ParseMcap(file.data(), file.size(), "m");
    ASSERT_FALSE(b.ok());
    EXPECT_EQ(b.status().code(), StatusCode::kUnsupported);
    EXPECT_NE(b.status().message().find("unknown chunk compression \"brotli\""), std::string::npos)
        << b.status().message();
  }
  tb::McapOptions plain;
  plain.compression = "";
  const auto file = tb::WriteMcap(msgs, plain);
  const auto recs = tb::McapRecords(file);
  const auto chunk =
      std::find_if(recs.begin(), recs.end(), [](const auto& r) { return r.op == 0x06; });
  ASSERT_NE(chunk, recs.end());
  // CRC mismatch: a flipped byte inside an uncompressed chunk's records.
  {
    auto bad = file;
    bad[chunk->offset + chunk->length - 3] ^= 0x10;
    auto b = ParseMcap(bad.data(), bad.size(), "m");
    ASSERT_FALSE(b.ok());
    EXPECT_EQ(b.status().code(), StatusCode::kCorruption);
    EXPECT_NE(b.status().message().find("Chunk CRC mismatch"), std::string::npos)
        << b.status().message();
    EXPECT_NE(b.status().message().find("byte " + std::to_string(chunk->offset)),
              std::string::npos);
  }
  // Truncated chunk: the records length claims more than the record holds.
  {
    auto bad = file;
    // Chunk content: start, end, uncompressed_size (8 each), crc (4), compression "" (4), records
    // length.
    const size_t len_at = chunk->offset + 9 + 8 + 8 + 8 + 4 + 4;
    uint64_t len;
    std::memcpy(&len, bad.data() + len_at, 8);
    len += 100;
    std::memcpy(bad.data() + len_at, &len, 8);
    auto b = ParseMcap(bad.data(), bad.size(), "m");
    ASSERT_FALSE(b.ok());
    EXPECT_NE(b.status().message().find("truncated chunk"), std::string::npos)
        << b.status().message();
  }
  // A corrupt zstd payload.
  {
    tb::McapOptions z;
    z.compression = "zstd";
    z.crc = false;
    auto zf = tb::WriteMcap(msgs, z);
    const auto zr = tb::McapRecords(zf);
    const auto zc = std::find_if(zr.begin(), zr.end(), [](const auto& r) { return r.op == 0x06; });
    // Cut the compressed frame short while keeping the framing consistent: shrink the records
    // length and the record length by 5 and drop the last 5 bytes of the frame.
    const size_t len_at = zc->offset + 9 + 8 + 8 + 8 + 4 + 4 + 4;
    uint64_t rl, recl;
    std::memcpy(&rl, zf.data() + len_at, 8);
    std::memcpy(&recl, zf.data() + zc->offset + 1, 8);
    rl -= 5;
    recl -= 5;
    std::memcpy(zf.data() + len_at, &rl, 8);
    std::memcpy(zf.data() + zc->offset + 1, &recl, 8);
    zf.erase(zf.begin() + static_cast<long>(zc->offset + zc->length - 5),
             zf.begin() + static_cast<long>(zc->offset + zc->length));
    auto b = ParseMcap(zf.data(), zf.size(), "m");
    ASSERT_FALSE(b.ok());
    EXPECT_NE(b.status().message().find("zstd chunk"), std::string::npos) << b.status().message();
  }
  // Not MCAP at all.
  const std::string text = "hello world, this is not a recording at all";
  auto b = ParseMcap(reinterpret_cast<const uint8_t*>(text.data()), text.size(), "t");
  ASSERT_FALSE(b.ok());
  EXPECT_NE(b.status().message().find("not an MCAP file"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::io::mcap
