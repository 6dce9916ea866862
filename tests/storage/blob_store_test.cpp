// DirBlobStore (storage/blob_store.h): content-addressed files, temp -> fsync -> rename, durable
// at Sync, listed for fsck/gc.
#include "storage/blob_store.h"

#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <fstream>

#include "storage/hash.h"
#include "tests/common/test_support.h"

namespace mapkeep::storage {
namespace {

namespace fs = std::filesystem;

std::string IdOf(const std::vector<uint8_t>& b) { return HashToHex(Hash64(b.data(), b.size())); }

TEST(DirBlobStore, PutReadListRemove) {
  testing::TempDir tmp;
  fs::create_directories(tmp.path() + "/tmp");
  std::atomic<int> n{0};
  FaultInjectionEnv env(DefaultEnv());
  auto store = OpenDirBlobStore(
      &env, tmp.path(), [&] { return tmp.path() + "/tmp/" + std::to_string(++n) + ".tmp"; });
  ASSERT_TRUE(store.ok()) << store.status().ToString();
  BlobStore& b = **store;
  const std::vector<uint8_t> bytes = {1, 2, 3, 4, 5, 6, 7, 8, 9};
  const std::string id = IdOf(bytes);
  BlobWriteBatch batch;
  auto first = b.Put(id, bytes.data(), bytes.size(), &batch);
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  EXPECT_FALSE(*first);
  auto again = b.Put(id, bytes.data(), bytes.size(), &batch);
  ASSERT_TRUE(again.ok());
  EXPECT_TRUE(*again) << "the same content is re-used, not rewritten";
  ASSERT_TRUE(b.Sync(&batch).ok());
  // Durable after Sync: a power cut keeps it.
  ASSERT_TRUE(env.DropUnsyncedData().ok());
  std::vector<uint8_t> out;
  ASSERT_TRUE(b.ReadInto(id, 1 << 20, &out).ok());
  EXPECT_EQ(out, bytes);
  EXPECT_EQ(*b.Size(id), bytes.size());
  EXPECT_EQ(b.Locate(id), tmp.path() + "/blobs/" + id.substr(0, 2) + "/" + id + ".blob");
  EXPECT_EQ(b.Put("../../etc/passwd", bytes.data(), bytes.size(), &batch).status().code(),
            StatusCode::kInvalidArgument);
  // Listing: blobs, and anything else named for fsck.
  std::ofstream(tmp.path() + "/blobs/00/junk") << "x";
  std::vector<std::string> unexpected;
  auto ids = b.List(&unexpected);
  ASSERT_TRUE(ids.ok());
  EXPECT_EQ(*ids, std::vector<std::string>{id});
  ASSERT_EQ(unexpected.size(), 1u);
  EXPECT_NE(unexpected[0].find("blobs/00/junk"), std::string::npos);
  ASSERT_TRUE(b.Remove(id, &batch).ok());
  ASSERT_TRUE(b.Sync(&batch).ok());
  EXPECT_FALSE(b.Exists(id));
  EXPECT_EQ(b.ReadInto(id, 1 << 20, &out).code(), StatusCode::kNotFound);
  EXPECT_TRUE(b.Remove(id, &batch).ok()) << "removing an absent blob is fine";
}

}  // namespace
}  // namespace mapkeep::storage
