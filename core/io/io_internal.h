#pragma once
// Internals shared by the readers of core/io (not part of the public API).

#include <cstdint>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/io/cloud_io.h"

namespace mapkeep::io::internal {

/// A read-only view of a whole file (mmap'ed, populated in one call; falls back to read()).
class MappedFile {
 public:
  MappedFile() = default;
  ~MappedFile();
  MappedFile(MappedFile&& o) noexcept { *this = std::move(o); }
  MappedFile& operator=(MappedFile&& o) noexcept;
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;

  const uint8_t* data() const { return data_; }
  size_t size() const { return size_; }

 private:
  friend Result<MappedFile> MapFile(const std::string& path);
  const uint8_t* data_ = nullptr;
  size_t size_ = 0;
  void* map_ = nullptr;           // non-null when mmap'ed
  std::vector<uint8_t> buffer_;   // used when mmap is not possible (e.g. empty files)
};
Result<MappedFile> MapFile(const std::string& path);

/// How a reader treats NaN/Inf points: the public readers drop them; the session loader keeps
/// them until per-point labels/scores have been attached (their counts refer to the file).
struct DecodeOptions {
  bool keep_non_finite = false;
};

Result<PointCloud> ParsePcdImpl(const uint8_t* data, size_t size, const std::string& name,
                                ReadReport* report, const DecodeOptions& opts);
Result<PointCloud> ParsePlyImpl(const uint8_t* data, size_t size, const std::string& name,
                                ReadReport* report, const DecodeOptions& opts);
Result<PointCloud> ParseKittiBinImpl(const uint8_t* data, size_t size, const std::string& name,
                                     ReadReport* report, const DecodeOptions& opts);
Result<PointCloud> ParseLasImpl(const uint8_t* data, size_t size, const std::string& name,
                                ReadReport* report, Eigen::Vector3d* origin_offset,
                                const DecodeOptions& opts);
/// ReadCloud with options (dispatch on the extension).
Result<PointCloud> ReadCloudImpl(const std::string& path, ReadReport* report,
                                 const DecodeOptions& opts);

// ---- scalar types and the field mapping shared by PCD, PLY and LAS ----
enum class Scalar : uint8_t { kI8, kU8, kI16, kU16, kI32, kU32, kI64, kU64, kF32, kF64 };
size_t ScalarSize(Scalar s);
bool ScalarIsInteger(Scalar s);

enum class Target : uint8_t {
  kNone, kX, kY, kZ, kIntensity, kLabel, kClass, kInstance, kConfidence, kTimestamp, kChange,
  kFirstSeen, kLastSeen, kScanIndex
};
/// The target of a file field name (case-insensitive); kNone when not mapped.
Target TargetForName(std::string_view name);

/// One field of a binary record: value i is at base + offset + i * stride.
struct Column {
  Target target = Target::kNone;
  Scalar type = Scalar::kF32;
  size_t offset = 0;
  size_t stride = 0;
  bool big_endian = false;
};

/// Allocates the fields the columns map to (cloud must be sized to n) and decodes them.
/// Column targets must be distinct (callers keep the first of duplicates).
void DecodeColumns(const uint8_t* base, size_t n, const std::vector<Column>& columns,
                   PointCloud* cloud);

/// Adds the field for `target` (if absent) to a cloud of size n.
void EnsureTarget(Target target, PointCloud* cloud);
/// Stores one value (ascii readers). `is_int64` marks 64-bit integer time fields (ns).
void StoreValue(Target target, size_t i, double v, bool is_int64, PointCloud* cloud);

/// Drops non-finite points unless opts say otherwise; fills report->points_in_file and
/// dropped_non_finite.
void FinishCloud(PointCloud* cloud, ReadReport* report, const DecodeOptions& opts);

/// Splits on spaces/tabs.
std::vector<std::string_view> SplitWs(std::string_view s);
/// Same, into a reused vector (no allocation once it has grown).
void SplitWsInto(std::string_view s, std::vector<std::string_view>* out);
/// Parses a double (accepts nan/inf, a leading '+'); false on garbage.
bool ParseDouble(std::string_view s, double* v);
bool ParseInt64(std::string_view s, int64_t* v);
std::string Lower(std::string_view s);
/// The file name part of a path (for messages).
std::string BaseName(const std::string& path);

template <typename T>
inline T LoadLe(const uint8_t* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}
template <typename T>
inline void StoreLe(uint8_t* p, T v) {
  std::memcpy(p, &v, sizeof(T));
}

/// Asks for transparent huge pages on the untouched interior of a large fresh buffer: first touch
/// of 4 KB pages costs ~15-50 us each on the target VMs, 2 MB pages make it ~20x cheaper.
/// No-op for buffers below 4 MiB. Must be called before the memory is first written.
void AdviseHugePages(const void* p, size_t bytes);

/// v = n copies of `value`, allocated with AdviseHugePages.
template <typename T>
void AllocateFilled(std::vector<T>* v, size_t n, T value) {
  std::vector<T>().swap(*v);
  v->reserve(n);
  AdviseHugePages(v->data(), n * sizeof(T));
  v->assign(n, value);
}
/// v sized to n without initialising trivially-constructible element storage more than needed
/// (Eigen vectors are left uninitialised by resize).
template <typename T>
void AllocateUninit(std::vector<T>* v, size_t n) {
  std::vector<T>().swap(*v);
  v->reserve(n);
  AdviseHugePages(v->data(), n * sizeof(T));
  v->resize(n);
}

/// A growable byte buffer for writers.
struct ByteWriter {
  std::vector<uint8_t> bytes;
  void Append(const void* p, size_t n) {
    const auto* b = static_cast<const uint8_t*>(p);
    bytes.insert(bytes.end(), b, b + n);
  }
  void Append(std::string_view s) { Append(s.data(), s.size()); }
};

}  // namespace mapkeep::io::internal

namespace mapkeep::io::internal {

// ---- what the writers emit ----
struct OutField {
  std::string name;
  Scalar type;
  Field field;   // which cloud field (x y z use kScanIndex as a dummy with name "x"/"y"/"z")
  int axis = -1; // 0,1,2 for x y z
};
/// x y z, then every present field in bit order (intensity label instance confidence
/// timestamp change first_seen last_seen scan_index).
std::vector<OutField> OutFieldsFor(const PointCloud& cloud);
size_t RecordSize(const std::vector<OutField>& fields);
/// Row-major records, little endian (or big endian when asked).
void PackRecords(const PointCloud& cloud, const std::vector<OutField>& fields, uint8_t* dst,
                 bool big_endian);
/// Column-major (each field for all points, in order): binary_compressed PCD.
void PackColumnMajor(const PointCloud& cloud, const std::vector<OutField>& fields, uint8_t* dst);
/// Shortest text that reads back to the same value.
void AppendAscii(const PointCloud& cloud, const OutField& f, size_t i, std::string* out);

}  // namespace mapkeep::io::internal
