// CDR (XCDR1 little-endian) decoding of the ROS 2 messages of cdr.h.
// Message definitions: sensor_msgs/PointCloud2 + PointField, std_msgs/Header,
// builtin_interfaces/Time, geometry_msgs Pose / PoseWithCovariance / Transform(Stamped),
// nav_msgs/Odometry, tf2_msgs/TFMessage (ROS 2 Humble; unchanged through Jazzy).

#include "core/io/cdr.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "core/io/io_internal.h"

namespace mapkeep::io::ros {
namespace {

using internal::Column;
using internal::Scalar;
using internal::Target;

class CdrReader {
 public:
  CdrReader(const uint8_t* data, size_t size, const std::string& where)
      : d_(data), size_(size), where_(where) {}

  Status Start() {
    if (size_ < 4)
      return Err(0, "truncated: " + std::to_string(size_) +
                        " bytes, a CDR message needs a 4-byte encapsulation header");
    const uint8_t kind = d_[1];
    if (d_[0] != 0)
      return Err(0, "not a CDR encapsulation header (first byte " + std::to_string(d_[0]) + ")");
    if (kind == 0x00)
      return Status::Unsupported(where_ +
                                 ": big-endian CDR (CDR_BE) is not supported; rosbag2 "
                                 "records little-endian CDR");
    if (kind >= 0x06 && kind <= 0x0b)
      return Status::Unsupported(where_ + ": XCDR2 encoding (encapsulation kind " +
                                 std::to_string(kind) +
                                 ") is not supported; only XCDR1 little-endian (CDR_LE) is read");
    if (kind != 0x01) return Err(0, "unknown CDR encapsulation kind " + std::to_string(kind));
    pos_ = 4;
    return Status::Ok();
  }

  template <typename T>
  Status Read(T* v, const char* what) {
    MAPKEEP_RETURN_IF_ERROR(Align(sizeof(T), what));
    if (size_ - pos_ < sizeof(T)) return Truncated(what);
    std::memcpy(v, d_ + pos_, sizeof(T));
    pos_ += sizeof(T);
    return Status::Ok();
  }

  Status ReadString(std::string* s, const char* what) {
    uint32_t n = 0;
    MAPKEEP_RETURN_IF_ERROR(Read(&n, what));
    if (n > size_ - pos_) return Truncated(what);
    // The length counts the terminating NUL; 0 is tolerated (some writers emit it for "").
    size_t len = n;
    if (n > 0) {
      if (d_[pos_ + n - 1] != 0)
        return Err(pos_, std::string(what) + ": string not NUL-terminated");
      len = n - 1;
    }
    s->assign(reinterpret_cast<const char*>(d_ + pos_), len);
    pos_ += n;
    return Status::Ok();
  }

  // A sequence count, checked against the bytes left (each element takes >= min_elem_bytes).
  Status ReadCount(uint32_t* n, size_t min_elem_bytes, const char* what) {
    MAPKEEP_RETURN_IF_ERROR(Read(n, what));
    if (min_elem_bytes > 0 && *n > (size_ - pos_) / min_elem_bytes)
      return Err(pos_, std::string(what) + ": sequence of " + std::to_string(*n) +
                           " elements does not fit in the " + std::to_string(size_ - pos_) +
                           " bytes left (truncated)");
    return Status::Ok();
  }

  // n raw bytes (uint8[] payload).
  Status Bytes(size_t n, const uint8_t** out, const char* what) {
    if (n > size_ - pos_) return Truncated(what);
    *out = d_ + pos_;
    pos_ += n;
    return Status::Ok();
  }

  Status Header(int64_t* stamp_ns, std::string* frame_id) {
    int32_t sec = 0;
    uint32_t nsec = 0;
    MAPKEEP_RETURN_IF_ERROR(Read(&sec, "header.stamp.sec"));
    MAPKEEP_RETURN_IF_ERROR(Read(&nsec, "header.stamp.nanosec"));
    if (nsec >= 1000000000u)
      return Err(pos_ - 4, "header.stamp.nanosec " + std::to_string(nsec) + " is not below 1e9");
    *stamp_ns = int64_t{sec} * 1000000000 + nsec;
    return ReadString(frame_id, "header.frame_id");
  }

  // geometry_msgs/Point|Vector3 then Quaternion (x y z w) -> T.
  Status Pose(Isometry3d* T, const char* what) {
    double v[7];
    for (double& x : v) MAPKEEP_RETURN_IF_ERROR(Read(&x, what));
    for (double x : v)
      if (!std::isfinite(x)) return Err(pos_, std::string(what) + " has a non-finite value");
    Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
    const double norm = q.norm();
    if (std::fabs(norm - 1.0) > 1e-3)
      return Err(pos_, std::string(what) + ": orientation quaternion has norm " +
                           std::to_string(norm) + " (not a rotation)");
    q.normalize();
    *T = Isometry3d::Identity();
    T->linear() = q.toRotationMatrix();
    T->translation() = Eigen::Vector3d(v[0], v[1], v[2]);
    return Status::Ok();
  }

  Status Skip(size_t n, const char* what) {
    if (n > size_ - pos_) return Truncated(what);
    pos_ += n;
    return Status::Ok();
  }

  size_t pos() const { return pos_; }
  size_t remaining() const { return size_ - pos_; }

  Status Err(size_t at, const std::string& what) const {
    return Status::InvalidArgument(where_ + ": byte " + std::to_string(at) + ": " + what);
  }

 private:
  Status Align(size_t a, const char* what) {
    const size_t rel = pos_ - 4;
    const size_t pad = (a - rel % a) % a;
    if (pad > size_ - pos_) return Truncated(what);
    pos_ += pad;
    return Status::Ok();
  }
  Status Truncated(const char* what) const {
    return Err(pos_, std::string("truncated while reading ") + what + " (message has " +
                         std::to_string(size_) + " bytes)");
  }

  const uint8_t* d_;
  size_t size_;
  size_t pos_ = 0;
  std::string where_;
};

// PointField datatypes (sensor_msgs/PointField).
bool ScalarFor(uint8_t datatype, Scalar* s) {
  switch (datatype) {
    case 1:
      *s = Scalar::kI8;
      return true;
    case 2:
      *s = Scalar::kU8;
      return true;
    case 3:
      *s = Scalar::kI16;
      return true;
    case 4:
      *s = Scalar::kU16;
      return true;
    case 5:
      *s = Scalar::kI32;
      return true;
    case 6:
      *s = Scalar::kU32;
      return true;
    case 7:
      *s = Scalar::kF32;
      return true;
    case 8:
      *s = Scalar::kF64;
      return true;
    default:
      return false;
  }
}

template <typename T>
T LoadAs(const uint8_t* p, bool big_endian) {
  uint8_t b[sizeof(T)];
  std::memcpy(b, p, sizeof(T));
  if (big_endian)
    for (size_t k = 0; k < sizeof(T) / 2; ++k) std::swap(b[k], b[sizeof(T) - 1 - k]);
  T v;
  std::memcpy(&v, b, sizeof(T));
  return v;
}

// One value of any PointField type as double.
double LoadScalar(const uint8_t* p, Scalar s, bool be) {
  switch (s) {
    case Scalar::kI8:
      return static_cast<int8_t>(p[0]);
    case Scalar::kU8:
      return p[0];
    case Scalar::kI16:
      return LoadAs<int16_t>(p, be);
    case Scalar::kU16:
      return LoadAs<uint16_t>(p, be);
    case Scalar::kI32:
      return LoadAs<int32_t>(p, be);
    case Scalar::kU32:
      return LoadAs<uint32_t>(p, be);
    case Scalar::kI64:
      return static_cast<double>(LoadAs<int64_t>(p, be));
    case Scalar::kU64:
      return static_cast<double>(LoadAs<uint64_t>(p, be));
    case Scalar::kF32:
      return LoadAs<float>(p, be);
    case Scalar::kF64:
      return LoadAs<double>(p, be);
  }
  return 0.0;
}

}  // namespace

Result<CloudMessage> DecodePointCloud2(const uint8_t* data, size_t size, const std::string& where) {
  CdrReader r(data, size, where);
  MAPKEEP_RETURN_IF_ERROR(r.Start());
  CloudMessage m;
  MAPKEEP_RETURN_IF_ERROR(r.Header(&m.stamp_ns, &m.frame_id));
  MAPKEEP_RETURN_IF_ERROR(r.Read(&m.height, "height"));
  MAPKEEP_RETURN_IF_ERROR(r.Read(&m.width, "width"));
  uint32_t num_fields = 0;
  // A PointField is at least 4 (name length) + 1 + 4 + 1 + 4 bytes.
  MAPKEEP_RETURN_IF_ERROR(r.ReadCount(&num_fields, 13, "fields"));
  struct F {
    std::string name;
    uint32_t offset = 0, count = 0;
    uint8_t datatype = 0;
  };
  std::vector<F> fields(num_fields);
  for (auto& f : fields) {
    MAPKEEP_RETURN_IF_ERROR(r.ReadString(&f.name, "fields[].name"));
    MAPKEEP_RETURN_IF_ERROR(r.Read(&f.offset, "fields[].offset"));
    MAPKEEP_RETURN_IF_ERROR(r.Read(&f.datatype, "fields[].datatype"));
    MAPKEEP_RETURN_IF_ERROR(r.Read(&f.count, "fields[].count"));
    m.fields.push_back(f.name);
  }
  uint8_t is_bigendian = 0, is_dense = 0;
  uint32_t point_step = 0, row_step = 0, data_len = 0;
  MAPKEEP_RETURN_IF_ERROR(r.Read(&is_bigendian, "is_bigendian"));
  MAPKEEP_RETURN_IF_ERROR(r.Read(&point_step, "point_step"));
  MAPKEEP_RETURN_IF_ERROR(r.Read(&row_step, "row_step"));
  MAPKEEP_RETURN_IF_ERROR(r.ReadCount(&data_len, 1, "data"));
  const size_t data_at = r.pos();
  const uint8_t* bytes = nullptr;
  MAPKEEP_RETURN_IF_ERROR(r.Bytes(data_len, &bytes, "data"));
  MAPKEEP_RETURN_IF_ERROR(r.Read(&is_dense, "is_dense"));
  const bool be = is_bigendian != 0;

  // Layout checks: every point's record inside its row, every row inside data.
  const uint64_t n = uint64_t{m.height} * m.width;
  if (n > 0 && point_step == 0) return r.Err(data_at, "point_step is 0 for a non-empty cloud");
  if (uint64_t{m.width} * point_step > row_step && m.height > 0 && m.width > 0)
    return r.Err(data_at, "row_step " + std::to_string(row_step) + " is less than width " +
                              std::to_string(m.width) + " x point_step " +
                              std::to_string(point_step));
  if (m.height > 0 && uint64_t{m.height} * row_step > data_len)
    return r.Err(data_at, "data has " + std::to_string(data_len) + " bytes, height " +
                              std::to_string(m.height) + " x row_step " + std::to_string(row_step) +
                              " needs " + std::to_string(uint64_t{m.height} * row_step));
  std::vector<Column> columns;
  const F* ring = nullptr;
  const F* time = nullptr;
  Scalar time_type = Scalar::kF32, ring_type = Scalar::kU16;
  bool seen[16] = {};
  for (const auto& f : fields) {
    Scalar s;
    if (!ScalarFor(f.datatype, &s))
      return r.Err(data_at, "field '" + f.name + "' has unknown datatype " +
                                std::to_string(f.datatype) + " (PointField types are 1-8)");
    if (uint64_t{f.offset} + internal::ScalarSize(s) > point_step)
      return r.Err(data_at, "field '" + f.name + "' at offset " + std::to_string(f.offset) +
                                " does not fit in point_step " + std::to_string(point_step));
    const std::string lower = internal::Lower(f.name);
    if (lower == "ring") {
      if (!internal::ScalarIsInteger(s))
        return r.Err(data_at, "field 'ring' must be an integer type");
      if (!ring) ring = &f, ring_type = s;
      continue;
    }
    const Target t = internal::TargetForName(f.name);
    if (t == Target::kNone || f.count == 0) continue;
    if (seen[static_cast<int>(t)]) continue;  // the first of duplicates wins
    seen[static_cast<int>(t)] = true;
    if (t == Target::kTimestamp) {
      time = &f;
      time_type = s;
      continue;
    }
    if (t != Target::kX && t != Target::kY && t != Target::kZ && t != Target::kIntensity)
      continue;  // labels etc. are not what a robot's driver publishes; skipped
    Column c;
    c.target = t;
    c.type = s;
    c.offset = f.offset;
    c.stride = point_step;
    c.big_endian = be;
    columns.push_back(c);
  }
  if (!seen[static_cast<int>(Target::kX)] || !seen[static_cast<int>(Target::kY)] ||
      !seen[static_cast<int>(Target::kZ)])
    return r.Err(
        data_at, "PointCloud2 has no x, y and z fields (fields: " + [&] {
          std::string s;
          for (const auto& f : fields) s += (s.empty() ? "" : " ") + f.name;
          return s.empty() ? std::string("none") : s;
        }() + ")");
  PointCloud& c = m.cloud;
  c.points.resize(n);
  c.intensity.resize(seen[static_cast<int>(Target::kIntensity)] ? n : 0);
  if (time) c.timestamp.resize(n);
  if (ring) m.ring.resize(n);
  // Rows are bounded by the data size (row_step >= width * point_step > 0) except when width is
  // 0, where there is nothing to read at all.
  const uint32_t rows = n > 0 ? m.height : 0;
  for (uint32_t row = 0; row < rows; ++row) {
    const uint8_t* base = bytes + size_t{row} * row_step;
    const size_t first = size_t{row} * m.width;
    PointCloud part;  // decode into a view-sized cloud, then move into place
    part.points.resize(m.width);
    if (c.has_intensity()) part.intensity.resize(m.width);
    internal::DecodeColumns(base, m.width, columns, &part);
    std::copy(part.points.begin(), part.points.end(), c.points.begin() + first);
    if (c.has_intensity())
      std::copy(part.intensity.begin(), part.intensity.end(), c.intensity.begin() + first);
    for (uint32_t col = 0; col < m.width; ++col) {
      const uint8_t* p = base + size_t{col} * point_step;
      if (time) {
        const double v = LoadScalar(p + time->offset, time_type, be);
        c.timestamp[first + col] = internal::ScalarIsInteger(time_type) ? v * 1e-9 : v;
      }
      if (ring) {
        const double v = LoadScalar(p + ring->offset, ring_type, be);
        m.ring[first + col] = static_cast<uint16_t>(std::clamp(v, 0.0, 65535.0));
      }
    }
  }
  // Drop holes (NaN/Inf) with their ring entries.
  std::vector<uint8_t> keep(n, 1);
  size_t kept = 0;
  for (size_t i = 0; i < n; ++i) {
    keep[i] = c.points[i].allFinite();
    kept += keep[i];
  }
  if (kept != n) {
    m.dropped_non_finite = n - kept;
    c = c.Filter(keep);
    if (ring) {
      size_t k = 0;
      for (size_t i = 0; i < n; ++i)
        if (keep[i]) m.ring[k++] = m.ring[i];
      m.ring.resize(k);
    }
  }
  return m;
}

Result<StampedTransform> DecodeOdometry(const uint8_t* data, size_t size,
                                        const std::string& where) {
  CdrReader r(data, size, where);
  MAPKEEP_RETURN_IF_ERROR(r.Start());
  StampedTransform t;
  MAPKEEP_RETURN_IF_ERROR(r.Header(&t.stamp_ns, &t.parent_frame));
  MAPKEEP_RETURN_IF_ERROR(r.ReadString(&t.child_frame, "child_frame_id"));
  MAPKEEP_RETURN_IF_ERROR(r.Pose(&t.T_parent_child, "pose.pose"));
  double cov;
  for (int k = 0; k < 36; ++k) MAPKEEP_RETURN_IF_ERROR(r.Read(&cov, "pose.covariance"));
  // twist (6 doubles) + covariance (36 doubles): present in every Odometry; checked, not used.
  for (int k = 0; k < 42; ++k) MAPKEEP_RETURN_IF_ERROR(r.Read(&cov, "twist"));
  return t;
}

Result<StampedTransform> DecodePoseStamped(const uint8_t* data, size_t size,
                                           const std::string& where) {
  CdrReader r(data, size, where);
  MAPKEEP_RETURN_IF_ERROR(r.Start());
  StampedTransform t;
  MAPKEEP_RETURN_IF_ERROR(r.Header(&t.stamp_ns, &t.parent_frame));
  MAPKEEP_RETURN_IF_ERROR(r.Pose(&t.T_parent_child, "pose"));
  return t;
}

Result<std::vector<StampedTransform>> DecodeTfMessage(const uint8_t* data, size_t size,
                                                      const std::string& where) {
  CdrReader r(data, size, where);
  MAPKEEP_RETURN_IF_ERROR(r.Start());
  uint32_t n = 0;
  // A TransformStamped is at least 8 (stamp) + 4 + 4 (two strings) + 56 (transform) bytes.
  MAPKEEP_RETURN_IF_ERROR(r.ReadCount(&n, 72, "transforms"));
  std::vector<StampedTransform> out(n);
  for (auto& t : out) {
    MAPKEEP_RETURN_IF_ERROR(r.Header(&t.stamp_ns, &t.parent_frame));
    MAPKEEP_RETURN_IF_ERROR(r.ReadString(&t.child_frame, "transforms[].child_frame_id"));
    MAPKEEP_RETURN_IF_ERROR(r.Pose(&t.T_parent_child, "transforms[].transform"));
  }
  return out;
}

}  // namespace mapkeep::io::ros
