// Test bag writer (bag_writer.h). Independent of core/io's readers: it writes bytes from the
// specs (MCAP spec, rosbag2_storage_sqlite3 schemas, DDS-XTypes XCDR1).

// GCC 12 false positive on vector::insert of byte ranges.
#pragma GCC diagnostic ignored "-Wnonnull"
#include "tests/io/bag_writer.h"

#include <lz4frame.h>
#include <sqlite3.h>
#include <zstd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <random>
#include <stdexcept>

namespace mapkeep::testing::bag {
namespace {

uint32_t Crc(const uint8_t* d, size_t n) {
  static std::array<uint32_t, 256> table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  uint32_t c = 0xFFFFFFFFu;
  for (size_t i = 0; i < n; ++i) c = table[(c ^ d[i]) & 0xFF] ^ (c >> 8);
  return ~c;
}

struct Buf {
  std::vector<uint8_t> b;
  template <typename T>
  void Put(T v) {
    const auto* p = reinterpret_cast<const uint8_t*>(&v);
    b.insert(b.end(), p, p + sizeof(T));
  }
  void Str(const std::string& s) {
    Put<uint32_t>(static_cast<uint32_t>(s.size()));
    b.insert(b.end(), s.begin(), s.end());
  }
  void Raw(const std::vector<uint8_t>& v) { b.insert(b.end(), v.begin(), v.end()); }
  void Record(uint8_t op, const Buf& content) {
    b.push_back(op);
    Put<uint64_t>(content.b.size());
    Raw(content.b);
  }
};

constexpr uint8_t kMagic[8] = {0x89, 'M', 'C', 'A', 'P', 0x30, '\r', '\n'};

std::vector<uint8_t> Compress(const std::string& how, const std::vector<uint8_t>& in) {
  if (how.empty()) return in;
  if (how == "zstd") {
    std::vector<uint8_t> out(ZSTD_compressBound(in.size()));
    const size_t n = ZSTD_compress(out.data(), out.size(), in.data(), in.size(), 3);
    if (ZSTD_isError(n)) throw std::runtime_error("zstd");
    out.resize(n);
    return out;
  }
  if (how == "lz4") {
    std::vector<uint8_t> out(LZ4F_compressFrameBound(in.size(), nullptr));
    const size_t n = LZ4F_compressFrame(out.data(), out.size(), in.data(), in.size(), nullptr);
    if (LZ4F_isError(n)) throw std::runtime_error("lz4");
    out.resize(n);
    return out;
  }
  // An unknown name: bytes as they are (for the "unknown compression" test).
  return in;
}

const char* Definition(const std::string& type) {
  if (type == "sensor_msgs/msg/PointCloud2")
    return "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool "
           "is_bigendian\n"
           "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n";
  return "# definition omitted in the test writer\n";
}

}  // namespace

CdrWriter::CdrWriter() { bytes = {0x00, 0x01, 0x00, 0x00}; }

void CdrWriter::Align(size_t a) {
  while ((bytes.size() - 4) % a != 0) bytes.push_back(0);
}

void CdrWriter::String(const std::string& s) {
  Put<uint32_t>(static_cast<uint32_t>(s.size() + 1));
  bytes.insert(bytes.end(), s.begin(), s.end());
  bytes.push_back(0);
}

void CdrWriter::Header(int64_t stamp_ns, const std::string& frame) {
  Put<int32_t>(static_cast<int32_t>(stamp_ns / 1000000000));
  Put<uint32_t>(static_cast<uint32_t>(stamp_ns % 1000000000));
  String(frame);
}

void CdrWriter::Pose(const Eigen::Isometry3d& T) {
  const Eigen::Quaterniond q(T.linear());
  Put<double>(T.translation().x());
  Put<double>(T.translation().y());
  Put<double>(T.translation().z());
  Put<double>(q.x());
  Put<double>(q.y());
  Put<double>(q.z());
  Put<double>(q.w());
}

std::vector<uint8_t> PointCloud2(int64_t stamp_ns, const std::string& frame, uint32_t height,
                                 uint32_t width, const std::vector<PointField>& fields,
                                 uint32_t point_step, const std::vector<uint8_t>& records,
                                 uint32_t row_padding) {
  CdrWriter w;
  w.Header(stamp_ns, frame);
  w.Put<uint32_t>(height);
  w.Put<uint32_t>(width);
  w.Put<uint32_t>(static_cast<uint32_t>(fields.size()));
  for (const auto& f : fields) {
    w.String(f.name);
    w.Put<uint32_t>(f.offset);
    w.Put<uint8_t>(f.datatype);
    w.Put<uint32_t>(f.count);
  }
  w.Put<uint8_t>(0);  // is_bigendian
  w.Put<uint32_t>(point_step);
  const uint32_t row_step = width * point_step + row_padding;
  w.Put<uint32_t>(row_step);
  std::vector<uint8_t> data;
  const uint32_t rows = (width > 0 || row_padding > 0) ? height : 0;  // nothing to write otherwise
  for (uint32_t r = 0; r < rows; ++r) {
    const auto* row = records.data() + size_t{r} * width * point_step;
    data.insert(data.end(), row, row + size_t{width} * point_step);
    data.insert(data.end(), row_padding, 0xEE);
  }
  w.Put<uint32_t>(static_cast<uint32_t>(data.size()));
  w.Raw(data.data(), data.size());
  w.Put<uint8_t>(1);  // is_dense
  return w.bytes;
}

std::vector<uint8_t> SimpleCloud(int64_t stamp_ns, const std::string& frame,
                                 const std::vector<Eigen::Vector4f>& xyzi, bool extras) {
  std::vector<PointField> fields = {{"x", 0, 7}, {"y", 4, 7}, {"z", 8, 7}, {"intensity", 12, 7}};
  const uint32_t step = extras ? 24 : 16;
  if (extras) {
    fields.push_back({"t", 16, 6});
    fields.push_back({"ring", 20, 4});
  }
  std::vector<uint8_t> rec(xyzi.size() * step, 0);
  for (size_t i = 0; i < xyzi.size(); ++i) {
    std::memcpy(rec.data() + i * step, xyzi[i].data(), 16);
    if (extras) {
      const uint32_t t = static_cast<uint32_t>(i * 1000);  // 1 us apart
      const uint16_t ring = static_cast<uint16_t>(i % 64);
      std::memcpy(rec.data() + i * step + 16, &t, 4);
      std::memcpy(rec.data() + i * step + 20, &ring, 2);
    }
  }
  return PointCloud2(stamp_ns, frame, 1, static_cast<uint32_t>(xyzi.size()), fields, step, rec);
}

std::vector<uint8_t> Odometry(int64_t stamp_ns, const std::string& parent, const std::string& child,
                              const Eigen::Isometry3d& T) {
  CdrWriter w;
  w.Header(stamp_ns, parent);
  w.String(child);
  w.Pose(T);
  for (int k = 0; k < 36; ++k) w.Put<double>(k == 0 ? 0.01 : 0.0);
  for (int k = 0; k < 6; ++k) w.Put<double>(0.5);
  for (int k = 0; k < 36; ++k) w.Put<double>(0.0);
  return w.bytes;
}

std::vector<uint8_t> PoseStamped(int64_t stamp_ns, const std::string& frame,
                                 const Eigen::Isometry3d& T) {
  CdrWriter w;
  w.Header(stamp_ns, frame);
  w.Pose(T);
  return w.bytes;
}

std::vector<uint8_t> TfMessage(const std::vector<Tf>& transforms) {
  CdrWriter w;
  w.Put<uint32_t>(static_cast<uint32_t>(transforms.size()));
  for (const auto& t : transforms) {
    w.Header(t.stamp_ns, t.parent);
    w.String(t.child);
    w.Pose(t.T);
  }
  return w.bytes;
}

std::vector<uint8_t> WriteMcap(const std::vector<Msg>& msgs, const McapOptions& o) {
  Buf f;
  f.b.assign(kMagic, kMagic + 8);
  {
    Buf h;
    h.Str("ros2");
    h.Str("mapkeep-test-writer");
    f.Record(0x01, h);
  }
  std::map<std::string, uint16_t> schema_ids, channel_ids;
  std::map<uint16_t, std::pair<std::string, uint16_t>> channel_info;  // id -> topic, schema
  auto schema_rec = [&](const std::string& type) {
    Buf s;
    s.Put<uint16_t>(schema_ids[type]);
    s.Str(type);
    s.Str("ros2msg");
    const std::string def = Definition(type);
    s.Put<uint32_t>(static_cast<uint32_t>(def.size()));
    s.b.insert(s.b.end(), def.begin(), def.end());
    return s;
  };
  auto channel_rec = [&](const std::string& topic) {
    const uint16_t id = channel_ids[topic];
    Buf c;
    c.Put<uint16_t>(id);
    c.Put<uint16_t>(channel_info[id].second);
    c.Str(topic);
    c.Str("cdr");
    Buf meta;
    meta.Str("offered_qos_profiles");
    meta.Str("");
    c.Put<uint32_t>(static_cast<uint32_t>(meta.b.size()));
    c.Raw(meta.b);
    return c;
  };
  // Declares schema + channel into `out` the first time a topic is seen.
  auto declare = [&](const Msg& m, Buf* out) {
    if (channel_ids.count(m.topic)) return;
    if (!schema_ids.count(m.type)) {
      const uint16_t sid = static_cast<uint16_t>(schema_ids.size() + 1);
      schema_ids[m.type] = sid;
      out->Record(0x03, schema_rec(m.type));
    }
    const uint16_t cid = static_cast<uint16_t>(channel_ids.size());
    channel_ids[m.topic] = cid;
    channel_info[cid] = {m.topic, schema_ids[m.type]};
    out->Record(0x04, channel_rec(m.topic));
  };
  auto message_rec = [&](const Msg& m, uint32_t seq) {
    Buf r;
    r.Put<uint16_t>(channel_ids[m.topic]);
    r.Put<uint32_t>(seq);
    r.Put<uint64_t>(static_cast<uint64_t>(m.log_time_ns));
    r.Put<uint64_t>(static_cast<uint64_t>(m.log_time_ns));
    r.Raw(m.data);
    return r;
  };
  struct ChunkIdx {
    uint64_t start, end, offset, length, mi_offset, mi_length, compressed, uncompressed;
    std::map<uint16_t, uint64_t> mi_offsets;
  };
  std::vector<ChunkIdx> chunk_index;
  if (!o.chunked) {
    for (size_t i = 0; i < msgs.size(); ++i) {
      declare(msgs[i], &f);
      f.Record(0x05, message_rec(msgs[i], static_cast<uint32_t>(i)));
    }
  } else {
    for (size_t first = 0; first < msgs.size(); first += o.chunk_messages) {
      const size_t last = std::min(msgs.size(), first + o.chunk_messages);
      Buf plain;
      std::map<uint16_t, std::vector<std::pair<uint64_t, uint64_t>>> index;
      uint64_t t0 = UINT64_MAX, t1 = 0;
      for (size_t i = first; i < last; ++i) {
        declare(msgs[i], &plain);
        index[channel_ids[msgs[i].topic]].push_back(
            {static_cast<uint64_t>(msgs[i].log_time_ns), plain.b.size()});
        plain.Record(0x05, message_rec(msgs[i], static_cast<uint32_t>(i)));
        t0 = std::min<uint64_t>(t0, msgs[i].log_time_ns);
        t1 = std::max<uint64_t>(t1, msgs[i].log_time_ns);
      }
      const std::vector<uint8_t> packed = Compress(o.compression, plain.b);
      Buf c;
      c.Put<uint64_t>(t0);
      c.Put<uint64_t>(t1);
      c.Put<uint64_t>(plain.b.size());
      c.Put<uint32_t>(o.crc ? Crc(plain.b.data(), plain.b.size()) : 0);
      c.Str(o.compression);
      c.Put<uint64_t>(packed.size());
      c.Raw(packed);
      ChunkIdx ci{t0, t1, f.b.size(), 0, 0, 0, packed.size(), plain.b.size(), {}};
      f.Record(0x06, c);
      ci.length = f.b.size() - ci.offset;
      ci.mi_offset = f.b.size();
      for (const auto& [ch, entries] : index) {
        Buf mi;
        mi.Put<uint16_t>(ch);
        mi.Put<uint32_t>(static_cast<uint32_t>(entries.size() * 16));
        for (const auto& [t, off] : entries) {
          mi.Put<uint64_t>(t);
          mi.Put<uint64_t>(off);
        }
        ci.mi_offsets[ch] = f.b.size();
        f.Record(0x07, mi);
      }
      ci.mi_length = f.b.size() - ci.mi_offset;
      chunk_index.push_back(ci);
    }
  }
  {
    Buf de;
    de.Put<uint32_t>(o.crc ? Crc(f.b.data() + 8, f.b.size() - 8) : 0);
    f.Record(0x0F, de);
  }
  uint64_t summary_start = 0;
  if (o.summary) {
    summary_start = f.b.size();
    for (const auto& [type, id] : schema_ids) f.Record(0x03, schema_rec(type));
    for (const auto& [topic, id] : channel_ids) f.Record(0x04, channel_rec(topic));
    for (const auto& ci : chunk_index) {
      Buf r;
      r.Put<uint64_t>(ci.start);
      r.Put<uint64_t>(ci.end);
      r.Put<uint64_t>(ci.offset);
      r.Put<uint64_t>(ci.length);
      r.Put<uint32_t>(static_cast<uint32_t>(ci.mi_offsets.size() * 10));
      for (const auto& [ch, off] : ci.mi_offsets) {
        r.Put<uint16_t>(ch);
        r.Put<uint64_t>(off);
      }
      r.Put<uint64_t>(ci.mi_length);
      r.Str(o.compression);
      r.Put<uint64_t>(ci.compressed);
      r.Put<uint64_t>(ci.uncompressed);
      f.Record(0x08, r);
    }
    Buf st;
    st.Put<uint64_t>(msgs.size());
    st.Put<uint16_t>(static_cast<uint16_t>(schema_ids.size()));
    st.Put<uint32_t>(static_cast<uint32_t>(channel_ids.size()));
    st.Put<uint32_t>(0);  // attachments
    st.Put<uint32_t>(0);  // metadata
    st.Put<uint32_t>(static_cast<uint32_t>(chunk_index.size()));
    st.Put<uint64_t>(msgs.empty() ? 0 : static_cast<uint64_t>(msgs.front().log_time_ns));
    st.Put<uint64_t>(msgs.empty() ? 0 : static_cast<uint64_t>(msgs.back().log_time_ns));
    st.Put<uint32_t>(0);  // channel message counts map (empty)
    f.Record(0x0B, st);
  }
  {
    const size_t footer_at = f.b.size();
    Buf ft;
    ft.Put<uint64_t>(summary_start);
    ft.Put<uint64_t>(0);
    ft.Put<uint32_t>(0);
    f.Record(0x02, ft);
    if (o.crc) {  // CRC from the summary start (or the footer) through summary_offset_start
      const size_t from = summary_start ? summary_start : footer_at;
      const uint32_t c = Crc(f.b.data() + from, footer_at + 9 + 16 - from);
      std::memcpy(f.b.data() + footer_at + 9 + 16, &c, 4);
    }
  }
  f.b.insert(f.b.end(), kMagic, kMagic + 8);
  return f.b;
}

Eigen::Isometry3d DrivePose(double t) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(0.2 * t, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(1.5 * t, 0.4 * t, 0.02 * t);
  return T;
}

std::vector<Msg> MakeDrive(int clouds, int points, uint32_t seed, Truth* truth, bool extras) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-20.0f, 20.0f), h(-1.0f, 4.0f), in(0.0f, 255.0f);
  std::vector<Msg> msgs;
  const int64_t odom_period = 20000000, cloud_period = 100000000, cloud_offset = 5000000;
  const int64_t end = kT0 + int64_t{clouds} * cloud_period + odom_period;
  for (int64_t t = kT0; t <= end; t += odom_period)
    msgs.push_back(
        {"/odom", "nav_msgs/msg/Odometry", t,
         Odometry(t, "odom", "base_link", DrivePose(static_cast<double>(t - kT0) * 1e-9))});
  for (int j = 0; j < clouds; ++j) {
    const int64_t t = kT0 + cloud_offset + int64_t{j} * cloud_period;
    std::vector<Eigen::Vector4f> pts(static_cast<size_t>(points));
    for (auto& p : pts) p = Eigen::Vector4f(u(rng), u(rng), h(rng), std::floor(in(rng)));
    msgs.push_back({"/points", "sensor_msgs/msg/PointCloud2", t + 3000000,
                    SimpleCloud(t, "base_link", pts, extras)});
    if (truth) {
      truth->clouds.push_back(pts);
      truth->stamps_ns.push_back(t);
      truth->T_odom_base.push_back(DrivePose(static_cast<double>(t - kT0) * 1e-9));
    }
  }
  std::stable_sort(msgs.begin(), msgs.end(),
                   [](const Msg& a, const Msg& b) { return a.log_time_ns < b.log_time_ns; });
  return msgs;
}

std::vector<RecordSpan> McapRecords(const std::vector<uint8_t>& file) {
  std::vector<RecordSpan> out;
  size_t at = 8;
  while (at + 9 <= file.size() - 8) {
    uint64_t len;
    std::memcpy(&len, file.data() + at + 1, 8);
    out.push_back({file[at], at, static_cast<size_t>(9 + len)});
    at += 9 + static_cast<size_t>(len);
  }
  return out;
}

void WriteDb3(const std::string& path, const std::vector<Msg>& msgs, int v) {
  sqlite3* db = nullptr;
  if (sqlite3_open(path.c_str(), &db) != SQLITE_OK) throw std::runtime_error("sqlite open");
  auto exec = [&](const std::string& sql) {
    char* err = nullptr;
    if (sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err) != SQLITE_OK) {
      std::string e = err ? err : "?";
      sqlite3_free(err);
      throw std::runtime_error("sqlite: " + e + " in " + sql);
    }
  };
  // rosbag2_storage_sqlite3 schemas: v1 (Foxy) topics without QoS; v2 + offered_qos_profiles;
  // v3 + schema table; v4 + type_description_hash and the metadata table.
  std::string topics =
      "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, "
      "serialization_format TEXT NOT NULL";
  if (v >= 2) topics += ", offered_qos_profiles TEXT NOT NULL";
  if (v >= 4) topics += ", type_description_hash TEXT NOT NULL";
  exec(topics + ")");
  exec(
      "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER "
      "NOT NULL, "
      "data BLOB NOT NULL)");
  exec("CREATE INDEX timestamp_idx ON messages (timestamp ASC)");
  if (v >= 3) {
    exec("CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL)");
    exec("INSERT INTO schema VALUES(" + std::to_string(v) + ", 'humble')");
  }
  if (v >= 4)
    exec(
        "CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata "
        "TEXT NOT NULL)");
  std::map<std::string, int> ids;
  exec("BEGIN");
  for (const auto& m : msgs) {
    if (ids.count(m.topic)) continue;
    const int id = static_cast<int>(ids.size()) + 1;
    ids[m.topic] = id;
    std::string sql = "INSERT INTO topics VALUES(" + std::to_string(id) + ", '" + m.topic + "', '" +
                      m.type + "', 'cdr'";
    if (v >= 2) sql += ", ''";
    if (v >= 4) sql += ", 'RIHS01_00'";
    exec(sql + ")");
  }
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(db, "INSERT INTO messages(topic_id, timestamp, data) VALUES(?, ?, ?)", -1, &st,
                     nullptr);
  for (const auto& m : msgs) {
    sqlite3_bind_int(st, 1, ids[m.topic]);
    sqlite3_bind_int64(st, 2, m.log_time_ns);
    sqlite3_bind_blob(st, 3, m.data.data(), static_cast<int>(m.data.size()), SQLITE_TRANSIENT);
    if (sqlite3_step(st) != SQLITE_DONE) throw std::runtime_error("sqlite insert");
    sqlite3_reset(st);
  }
  sqlite3_finalize(st);
  exec("COMMIT");
  sqlite3_close(db);
}

void WriteMetadataYaml(const std::string& dir, const std::string& storage,
                       const std::string& file) {
  std::ofstream(dir + "/metadata.yaml")
      << "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: " << storage
      << "\n  duration:\n    nanoseconds: 0\n  relative_file_paths:\n    - " << file
      << "\n  topics_with_message_count: []\n";
}

}  // namespace mapkeep::testing::bag
