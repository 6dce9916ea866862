// proto: every message type round-trips; random and mutated frames decode to errors, never
// crash; the session archive rejects corrupted bytes with a message naming the problem.
#include <filesystem>
#include <fstream>
#include <random>

#include <gtest/gtest.h>

#include "proto/checksum.h"
#include "proto/keys.h"
#include "proto/session_archive.h"
#include "proto/wire.h"
#include "tests/common/test_support.h"

namespace mapkeep::proto {
namespace {

using nlohmann::json;

std::vector<Message> AllMessages() {
  const json base = {{"client", "robot-7/1"}, {"seq", 42u}};
  auto with = [&](json extra) {
    json h = base;
    h.update(extra);
    return h;
  };
  std::string bytes(1000, '\0');
  for (size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<char>(i * 7);
  return {
      {"hello", with({{"version", "0.1.0"}}), {}},
      {"ping", base, {}},
      {"create_map", with({{"name", "site"}, {"tile_size_m", 50.0}, {"metadata", {{"a", 1}}}}), {}},
      {"list_maps", base, {}},
      {"upload_begin", with({{"map", "site"}, {"session", {{"robot", "r7"}}}, {"total_bytes", 1000u},
                             {"checksum", Fnv1a64Hex(bytes)}, {"format", std::string(kArchiveFormat)}}), {}},
      {"upload_chunk", with({{"upload_id", "u-1"}, {"offset", 0u}, {"checksum", Fnv1a64Hex(bytes)}}), {bytes}},
      {"upload_status", with({{"upload_id", "u-1"}}), {}},
      {"upload_commit", with({{"upload_id", "u-1"}}), {}},
      {"job_status", with({{"job_id", 3u}}), {}},
      {"list_jobs", with({{"map", "site"}, {"state", "queued"}, {"limit", 10u}}), {}},
      {"cancel_job", with({{"job_id", 3u}}), {}},
      {"list_versions", with({{"map", "site"}}), {}},
      {"show_version", with({{"map", "site"}, {"version", 2u}}), {}},
      {"history", with({{"map", "site"}, {"bbox", {0.0, 0.0, 10.0, 10.0}}}), {}},
      {"diff", with({{"map", "site"}, {"a", 1u}, {"b", 2u}, {"points", true}}), {}},
      {"export", with({{"map", "site"}, {"version", 2u}, {"format", "ply"}}), {}},
      {"export_chunk", with({{"export_id", "e-1"}, {"offset", 0u}, {"length", 1000u}}), {}},
      {"rollback", with({{"map", "site"}, {"to_version", 1u}, {"message", "bad"}, {"author", "op"}}), {}},
      {"tag", with({{"map", "site"}, {"version", 1u}, {"label", "survey"}}), {}},
      {"stats", base, {}},
      OkReply(42, {{"job_id", 3}}),
      OkReply(42, {{"offset", 0}}, {bytes, bytes}),
      ErrorReply(42, ErrorCode::kPermissionDenied, "robot may not roll back"),
  };
}

TEST(Wire, EveryMessageRoundTrips) {
  for (const Message& m : AllMessages()) {
    auto frames = Encode(m);
    ASSERT_TRUE(frames.ok()) << m.type;
    EXPECT_EQ((*frames)[0], "MAPKEEP1");
    DecodeResult d = Decode(*frames);
    ASSERT_TRUE(d.ok()) << m.type << ": " << d.error.message;
    EXPECT_EQ(d.message->type, m.type);
    EXPECT_EQ(d.message->header, m.header);
    EXPECT_EQ(d.message->payload, m.payload);
    EXPECT_EQ(d.seq, 42u);
    if (m.header.contains("client")) {
      EXPECT_EQ(ValidateRequestHeader(d.message->header), "");
    }
  }
}

TEST(Wire, ErrorCodesAreStableNames) {
  EXPECT_STREQ(ErrorCodeName(ErrorCode::kBadMessage), "BAD_MESSAGE");
  EXPECT_STREQ(ErrorCodeName(ErrorCode::kPermissionDenied), "PERMISSION_DENIED");
  for (int c = 0; c <= static_cast<int>(ErrorCode::kInternal); ++c) {
    auto code = static_cast<ErrorCode>(c);
    EXPECT_EQ(ErrorCodeFromName(ErrorCodeName(code)), code);
  }
  EXPECT_FALSE(ErrorCodeFromName("NOPE").has_value());
}

TEST(Wire, SpecificMalformationsNameTheProblem) {
  Frames ok = *Encode({"ping", {{"client", "c"}, {"seq", 1u}}, {}});
  Frames f = ok;
  f[0] = "MAPKEEP2";
  auto d = Decode(f);
  EXPECT_EQ(d.error.code, ErrorCode::kUnsupportedVersion);
  f = ok;
  f[2] = "{not json";
  d = Decode(f);
  EXPECT_EQ(d.error.code, ErrorCode::kBadMessage);
  EXPECT_NE(d.error.message.find("JSON"), std::string::npos);
  f = ok;
  f[2] = "[1,2]";
  EXPECT_NE(Decode(f).error.message.find("object"), std::string::npos);
  f = ok;
  f.resize(2);
  EXPECT_NE(Decode(f).error.message.find("frames"), std::string::npos);
  f = ok;
  f[1] = "PING";
  EXPECT_EQ(Decode(f).error.code, ErrorCode::kBadMessage);
  f = ok;
  f.push_back(std::string(kMaxPayloadBytes + 1, 'x'));
  EXPECT_NE(Decode(f).error.message.find("limit"), std::string::npos);
  f = ok;
  f[2] = std::string(kMaxHeaderBytes + 1, ' ');
  EXPECT_EQ(Decode(f).error.code, ErrorCode::kBadMessage);
  // Wrong types in the request header.
  EXPECT_NE(ValidateRequestHeader({{"client", 5}, {"seq", 1u}}), "");
  EXPECT_NE(ValidateRequestHeader({{"client", "c"}, {"seq", -1}}), "");
  EXPECT_NE(ValidateRequestHeader({{"client", "c"}, {"seq", "1"}}), "");
  EXPECT_NE(ValidateRequestHeader({{"client", std::string(65, 'c')}, {"seq", 1u}}), "");
  // Typed accessors.
  json h = {{"n", -3}, {"s", 1}, {"b", {1, 2, 3}}, {"bb", {0, 0, 1, "x"}}, {"inv", {2, 0, 1, 1}}};
  EXPECT_FALSE(GetUint(h, "n").ok());
  EXPECT_NE(GetString(h, "s").status().message().find("'s'"), std::string::npos);
  EXPECT_FALSE(GetString(h, "missing").ok());
  EXPECT_FALSE(GetOptBBox(h, "b").ok());
  EXPECT_FALSE(GetOptBBox(h, "bb").ok());
  EXPECT_FALSE(GetOptBBox(h, "inv").ok());
  EXPECT_TRUE(GetOptBBox(h, "absent").ok());
}

std::string RandomBytes(std::mt19937_64& rng, size_t max_len) {
  std::uniform_int_distribution<size_t> len(0, max_len);
  std::string s(len(rng), '\0');
  for (auto& c : s) c = static_cast<char>(rng() & 0xFF);
  return s;
}

// Thousands of random and mutated messages: Decode never throws or crashes, and every valid
// result is a consistent Message (typed accessors then never throw either).
TEST(Wire, FuzzRandomAndMutatedFramesNeverCrash) {
  std::mt19937_64 rng(1234);
  auto corpus = AllMessages();
  int decoded_ok = 0, errors = 0;
  for (int iter = 0; iter < 20000; ++iter) {
    Frames f;
    if (iter % 4 == 0) {
      size_t n = rng() % 9;
      for (size_t i = 0; i < n; ++i) f.push_back(RandomBytes(rng, 64));
      if (n > 0 && rng() % 2) f[0] = "MAPKEEP1";
    } else {
      f = *Encode(corpus[rng() % corpus.size()]);
      int mutations = 1 + static_cast<int>(rng() % 4);
      for (int k = 0; k < mutations; ++k) {
        size_t fi = rng() % f.size();
        std::string& s = f[fi];
        switch (rng() % 6) {
          case 0: if (!s.empty()) s[rng() % s.size()] = static_cast<char>(rng()); break;
          case 1: s.resize(s.empty() ? 0 : rng() % s.size()); break;  // truncate
          case 2: s.insert(s.begin() + static_cast<long>(s.empty() ? 0 : rng() % s.size()), static_cast<char>(rng())); break;
          case 3: f.erase(f.begin() + static_cast<long>(fi)); break;
          case 4: f.push_back(RandomBytes(rng, 32)); break;
          case 5: if (fi == 2) s = "{\"client\":\"x\",\"seq\":18446744073709551615,\"offset\":1e400}"; break;
        }
        if (f.empty()) break;
      }
    }
    DecodeResult d = Decode(f);
    if (d.ok()) {
      ++decoded_ok;
      const json& h = d.message->header;
      ASSERT_TRUE(h.is_object());
      (void)ValidateRequestHeader(h);
      (void)GetUint(h, "offset");
      (void)GetString(h, "map");
      (void)GetOptBBox(h, "bbox");
      (void)Encode(*d.message);
    } else {
      ++errors;
      EXPECT_FALSE(d.error.message.empty());
    }
  }
  EXPECT_GT(errors, 5000);
  EXPECT_GT(decoded_ok, 100);
}

TEST(Checksum, KnownVectors) {
  EXPECT_EQ(Fnv1a64Hex(""), "cbf29ce484222325");
  EXPECT_EQ(Fnv1a64Hex("a"), "af63dc4c8601ec8c");
  Fnv1a64 h;
  h.Update("hello ");
  h.Update("world");
  EXPECT_EQ(h.Hex(), Fnv1a64Hex("hello world"));
}

TEST(SessionArchive, PackParseUnpackRoundTripAndRejectsCorruption) {
  testing::TempDir tmp;
  std::filesystem::path root(tmp.path());
  auto dir = root / "sess";
  std::filesystem::create_directories(dir / "scans");
  { std::ofstream(dir / "session.json") << R"({"format":"mapkeep-session/1","robot":"r"})"; }
  { std::ofstream(dir / "poses.txt") << "1 0 0 0 0 1 0 0 0 0 1 0\n"; }
  { std::ofstream(dir / "scans" / "000000.bin", std::ios::binary) << std::string(64, 'x'); }
  auto packed = PackSessionDirectory(dir.string());
  ASSERT_TRUE(packed.ok()) << packed.status().ToString();
  auto entries = ParseArchive(*packed);
  ASSERT_TRUE(entries.ok()) << entries.status().ToString();
  ASSERT_EQ(entries->size(), 3u);
  EXPECT_EQ((*entries)[1].path, "scans/000000.bin");
  EXPECT_EQ((*entries)[1].size, 64u);
  auto arch = root / "a.mks";
  { std::ofstream(arch, std::ios::binary) << *packed; }
  ASSERT_TRUE(UnpackArchiveFile(arch.string(), (root / "out").string()).ok());
  EXPECT_EQ(std::filesystem::file_size(root / "out" / "scans" / "000000.bin"), 64u);

  // Truncation anywhere is detected.
  for (size_t cut = 0; cut < packed->size(); cut += 7) {
    auto r = ParseArchive(std::string_view(*packed).substr(0, cut));
    EXPECT_FALSE(r.ok()) << cut;
    EXPECT_EQ(r.status().code(), StatusCode::kCorruption);
  }
  // An oversized size field is rejected with a message naming it.
  std::string bad = *packed;
  size_t size_at = 12 + 2 + std::string("poses.txt").size();
  bad[size_at + 7] = '\x7f';
  auto r = ParseArchive(bad);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("claims"), std::string::npos);
  // A path escaping the directory is rejected.
  EXPECT_FALSE(IsSafeArchivePath("../etc/passwd"));
  EXPECT_FALSE(IsSafeArchivePath("/abs"));
  EXPECT_FALSE(IsSafeArchivePath("a//b"));
  EXPECT_TRUE(IsSafeArchivePath("scans/000001.bin"));
  // Random bytes never crash the parser.
  std::mt19937_64 rng(7);
  for (int i = 0; i < 3000; ++i) {
    std::string s = *packed;
    for (int k = 0; k < 3; ++k) s[rng() % s.size()] = static_cast<char>(rng());
    (void)ParseArchive(s);
  }
}

TEST(Keys, GenerateWriteReadAndRejectMismatch) {
  auto k = GenerateKeyPair();
  ASSERT_TRUE(k.ok()) << k.status().ToString();
  EXPECT_TRUE(IsValidZ85Key(k->public_key));
  testing::TempDir tmp;
  std::filesystem::path root(tmp.path());
  std::string base = (root / "robot").string();
  ASSERT_TRUE(WriteKeyFiles(base, *k).ok());
  EXPECT_FALSE(WriteKeyFiles(base, *k).ok());  // never overwrites
  auto sec = ReadKeyFile(base + ".key");
  ASSERT_TRUE(sec.ok()) << sec.status().ToString();
  EXPECT_EQ(sec->secret_key, k->secret_key);
  auto pub = ReadKeyFile(base + ".pub");
  ASSERT_TRUE(pub.ok());
  EXPECT_TRUE(pub->secret_key.empty());
  auto other = *GenerateKeyPair();
  { std::ofstream(root / "mix.key") << json{{"public_key", other.public_key}, {"secret_key", k->secret_key}}.dump(); }
  auto mix = ReadKeyFile((root / "mix.key").string());
  ASSERT_FALSE(mix.ok());
  EXPECT_NE(mix.status().message().find("does not match"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::proto
