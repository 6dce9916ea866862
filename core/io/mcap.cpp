// MCAP reader (mcap.h). Record framing: opcode uint8, length uint64 LE, content. Strings are
// uint32 length + bytes, byte arrays uint32 or uint64 length + bytes, maps uint32 byte length.

#include "core/io/mcap.h"

#include <lz4frame.h>
#include <zstd.h>

#include <algorithm>
#include <array>
#include <cstring>
#include <map>

#include "core/io/io_internal.h"

namespace mapkeep::io::mcap {
namespace {

using internal::LoadLe;

// Decompressed chunks may not exceed this (a recording's chunks are a few MB; rosbag2's default
// is 768 KiB), so a corrupt uncompressed_size cannot make us allocate gigabytes.
constexpr uint64_t kMaxChunkBytes = uint64_t{1} << 31;

std::string Hex(uint32_t v) {
  char buf[16];
  std::snprintf(buf, sizeof(buf), "0x%08x", v);
  return buf;
}

const char* OpName(uint8_t op) {
  switch (op) {
    case kHeader:
      return "Header";
    case kFooter:
      return "Footer";
    case kSchema:
      return "Schema";
    case kChannel:
      return "Channel";
    case kMessage:
      return "Message";
    case kChunk:
      return "Chunk";
    case kMessageIndex:
      return "Message Index";
    case kChunkIndex:
      return "Chunk Index";
    case kAttachment:
      return "Attachment";
    case kAttachmentIndex:
      return "Attachment Index";
    case kStatistics:
      return "Statistics";
    case kMetadata:
      return "Metadata";
    case kMetadataIndex:
      return "Metadata Index";
    case kSummaryOffset:
      return "Summary Offset";
    case kDataEnd:
      return "Data End";
    default:
      return "unknown";
  }
}

// Bounds-checked cursor over one record's content.
class Cursor {
 public:
  Cursor(const uint8_t* p, size_t n, std::string what) : p_(p), n_(n), what_(std::move(what)) {}
  template <typename T>
  bool Get(T* v) {
    if (n_ - at_ < sizeof(T)) return false;
    *v = LoadLe<T>(p_ + at_);
    at_ += sizeof(T);
    return true;
  }
  bool String(std::string* s) {
    uint32_t len;
    if (!Get(&len) || len > n_ - at_) return false;
    s->assign(reinterpret_cast<const char*>(p_ + at_), len);
    at_ += len;
    return true;
  }
  bool SkipMap() {
    uint32_t len;
    if (!Get(&len) || len > n_ - at_) return false;
    at_ += len;
    return true;
  }
  bool Bytes64(const uint8_t** b, uint64_t* len) {
    if (!Get(len) || *len > n_ - at_) return false;
    *b = p_ + at_;
    at_ += static_cast<size_t>(*len);
    return true;
  }
  bool Bytes32(const uint8_t** b, uint32_t* len) {
    if (!Get(len) || *len > n_ - at_) return false;
    *b = p_ + at_;
    at_ += *len;
    return true;
  }
  const uint8_t* rest() const { return p_ + at_; }
  size_t rest_size() const { return n_ - at_; }

 private:
  const uint8_t* p_;
  size_t n_;
  size_t at_ = 0;
  std::string what_;
};

struct Parser {
  std::string name;
  std::vector<bag::Topic>* topics = nullptr;
  const bag::MessageFn* fn = nullptr;
  struct Schema {
    std::string name, encoding;
  };
  std::map<uint16_t, Schema> schemas;
  std::map<uint16_t, uint32_t> channel_topic;  // channel id -> topic index
  bool saw_header = false;

  Status Bad(size_t offset, const std::string& what) const {
    return Status::InvalidArgument(name + ": byte " + std::to_string(offset) + ": " + what);
  }

  // Parses the records in [p, p + n); `base` is the file offset of p (or of the chunk record
  // for records inside a chunk, `in_chunk` set).
  Status Records(const uint8_t* p, size_t n, size_t base, bool in_chunk, bool* footer_at) {
    size_t at = 0;
    while (at < n) {
      const size_t rec_off = base + (in_chunk ? 0 : at);
      if (n - at < 9)
        return Bad(rec_off, in_chunk ? "truncated record inside a chunk (" +
                                           std::to_string(n - at) + " bytes left, need 9)"
                                     : "truncated record header (" + std::to_string(n - at) +
                                           " bytes before the end)");
      const uint8_t op = p[at];
      const uint64_t len = LoadLe<uint64_t>(p + at + 1);
      if (len > n - at - 9)
        return Bad(rec_off, std::string(in_chunk ? "inside a chunk: " : "") + OpName(op) +
                                " record of " + std::to_string(len) + " bytes is truncated (" +
                                std::to_string(n - at - 9) + " bytes left)");
      const uint8_t* c = p + at + 9;
      MAPKEEP_RETURN_IF_ERROR(Record(op, c, static_cast<size_t>(len), rec_off, in_chunk));
      at += 9 + static_cast<size_t>(len);
      if (op == kFooter) {
        if (footer_at) *footer_at = true;
        if (at != n) return Bad(base + at, "bytes after the Footer record before the end magic");
        return Status::Ok();
      }
    }
    return Status::Ok();
  }

  Status Record(uint8_t op, const uint8_t* c, size_t len, size_t off, bool in_chunk) {
    Cursor cur(c, len, OpName(op));
    auto bad_field = [&](const char* f) {
      return Bad(off, std::string(OpName(op)) + " record: truncated field " + f);
    };
    if (in_chunk && op != kSchema && op != kChannel && op != kMessage)
      return Bad(off, std::string(OpName(op)) +
                          " record inside a chunk (only Schema, Channel "
                          "and Message may be chunked)");
    switch (op) {
      case kHeader: {
        std::string profile, library;
        if (!cur.String(&profile)) return bad_field("profile");
        if (!cur.String(&library)) return bad_field("library");
        saw_header = true;
        return Status::Ok();
      }
      case kSchema: {
        uint16_t id;
        Schema s;
        if (!cur.Get(&id)) return bad_field("id");
        if (!cur.String(&s.name)) return bad_field("name");
        if (!cur.String(&s.encoding)) return bad_field("encoding");
        const uint8_t* b;
        uint32_t bl;
        if (!cur.Bytes32(&b, &bl)) return bad_field("data");
        if (id == 0) return Bad(off, "Schema record with id 0 (reserved)");
        schemas[id] = std::move(s);
        return Status::Ok();
      }
      case kChannel: {
        uint16_t id, schema_id;
        std::string topic, encoding;
        if (!cur.Get(&id)) return bad_field("id");
        if (!cur.Get(&schema_id)) return bad_field("schema_id");
        if (!cur.String(&topic)) return bad_field("topic");
        if (!cur.String(&encoding)) return bad_field("message_encoding");
        if (!cur.SkipMap()) return bad_field("metadata");
        if (channel_topic.count(id)) return Status::Ok();  // repeated in chunks and summary
        bag::Topic t;
        t.name = topic;
        t.serialization = encoding;
        if (schema_id != 0) {
          auto it = schemas.find(schema_id);
          if (it == schemas.end())
            return Bad(off, "Channel " + std::to_string(id) + " (" + topic + ") refers to schema " +
                                std::to_string(schema_id) + ", which was not declared before it");
          t.type = it->second.name;
        }
        channel_topic[id] = static_cast<uint32_t>(topics->size());
        topics->push_back(std::move(t));
        return Status::Ok();
      }
      case kMessage: {
        uint16_t channel;
        uint32_t seq;
        uint64_t log_time, publish_time;
        if (!cur.Get(&channel)) return bad_field("channel_id");
        if (!cur.Get(&seq)) return bad_field("sequence");
        if (!cur.Get(&log_time)) return bad_field("log_time");
        if (!cur.Get(&publish_time)) return bad_field("publish_time");
        auto it = channel_topic.find(channel);
        if (it == channel_topic.end())
          return Bad(off, "Message on channel " + std::to_string(channel) +
                              ", which was not declared before it");
        bag::MessageView m;
        m.topic = it->second;
        m.log_time_ns = static_cast<int64_t>(log_time);
        m.data = cur.rest();
        m.size = cur.rest_size();
        return (*fn)(m);
      }
      case kChunk:
        return Chunk(cur, off);
      default:
        // Footer content is checked by the caller's position logic; index, summary, attachment
        // and metadata records are not needed to read the messages. Unknown opcodes: skipped.
        if (op == kFooter && len < 20) return bad_field("summary_start/summary_crc");
        if (op == kDataEnd && len < 4) return bad_field("data_section_crc");
        return Status::Ok();
    }
  }

  Status Chunk(Cursor& cur, size_t off) {
    uint64_t start_time, end_time, uncompressed_size;
    uint32_t crc;
    std::string compression;
    const uint8_t* recs;
    uint64_t recs_len;
    if (!cur.Get(&start_time) || !cur.Get(&end_time) || !cur.Get(&uncompressed_size) ||
        !cur.Get(&crc))
      return Bad(off, "Chunk record: truncated chunk header");
    if (!cur.String(&compression)) return Bad(off, "Chunk record: truncated compression name");
    if (!cur.Bytes64(&recs, &recs_len))
      return Bad(off, "truncated chunk: its records length exceeds the record");
    if (uncompressed_size > kMaxChunkBytes)
      return Bad(off, "Chunk uncompressed_size " + std::to_string(uncompressed_size) +
                          " exceeds the 2 GiB limit");
    std::vector<uint8_t> buf;
    const uint8_t* plain = recs;
    size_t plain_len = static_cast<size_t>(recs_len);
    if (compression.empty()) {
      if (recs_len != uncompressed_size)
        return Bad(off, "uncompressed Chunk holds " + std::to_string(recs_len) +
                            " bytes, its header says " + std::to_string(uncompressed_size));
    } else if (compression == "zstd") {
      buf.resize(static_cast<size_t>(uncompressed_size));
      const size_t r = ZSTD_decompress(buf.data(), buf.size(), recs, static_cast<size_t>(recs_len));
      if (ZSTD_isError(r))
        return Bad(off, std::string("truncated or corrupt zstd chunk: ") + ZSTD_getErrorName(r));
      if (r != uncompressed_size)
        return Bad(off, "zstd chunk decompressed to " + std::to_string(r) + " bytes, header says " +
                            std::to_string(uncompressed_size));
      plain = buf.data();
      plain_len = buf.size();
    } else if (compression == "lz4") {
      buf.resize(static_cast<size_t>(uncompressed_size));
      LZ4F_dctx* ctx = nullptr;
      if (LZ4F_isError(LZ4F_createDecompressionContext(&ctx, LZ4F_VERSION)))
        return Status::Internal(name + ": cannot create an LZ4 context");
      size_t out_at = 0, in_at = 0;
      size_t hint = 1;
      while (hint != 0 && in_at < recs_len) {
        size_t out_n = buf.size() - out_at, in_n = static_cast<size_t>(recs_len) - in_at;
        hint = LZ4F_decompress(ctx, buf.data() + out_at, &out_n, recs + in_at, &in_n, nullptr);
        if (LZ4F_isError(hint)) {
          const std::string e = LZ4F_getErrorName(hint);
          LZ4F_freeDecompressionContext(ctx);
          return Bad(off, "corrupt lz4 chunk: " + e);
        }
        out_at += out_n;
        in_at += in_n;
        if (out_n == 0 && in_n == 0) break;  // no progress: output full
      }
      LZ4F_freeDecompressionContext(ctx);
      if (hint != 0)
        return Bad(off, "truncated lz4 chunk: the LZ4 frame ends early (" + std::to_string(out_at) +
                            " of " + std::to_string(uncompressed_size) + " bytes)");
      if (out_at != uncompressed_size)
        return Bad(off, "lz4 chunk decompressed to " + std::to_string(out_at) +
                            " bytes, header says " + std::to_string(uncompressed_size));
      plain = buf.data();
      plain_len = buf.size();
    } else {
      return Status::Unsupported(name + ": byte " + std::to_string(off) +
                                 ": unknown chunk compression \"" + compression +
                                 "\" (supported: zstd, lz4, none)");
    }
    if (crc != 0) {
      const uint32_t got = Crc32(plain, plain_len);
      if (got != crc)
        return Status::Corruption(name + ": byte " + std::to_string(off) +
                                  ": Chunk CRC mismatch (records CRC-32 " + Hex(got) +
                                  ", header says " + Hex(crc) + ")");
    }
    return Records(plain, plain_len, off, /*in_chunk=*/true, nullptr);
  }
};

std::array<uint32_t, 256> MakeTable() {
  std::array<uint32_t, 256> t{};
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    t[i] = c;
  }
  return t;
}

}  // namespace

uint32_t Crc32(const uint8_t* data, size_t size, uint32_t crc) {
  static const std::array<uint32_t, 256> kTable = MakeTable();
  crc = ~crc;
  for (size_t i = 0; i < size; ++i) crc = kTable[(crc ^ data[i]) & 0xFF] ^ (crc >> 8);
  return ~crc;
}

Status ForEachMessage(const uint8_t* d, size_t size, const std::string& name,
                      std::vector<bag::Topic>* topics, const bag::MessageFn& fn) {
  if (size < 8 || std::memcmp(d, kMagic, 8) != 0)
    return Status::InvalidArgument(name + ": not an MCAP file (no MCAP magic at the start)");
  // Smallest file: magic, Header (9 + 8), Footer (9 + 20), magic.
  if (size < 8 + 17 + 29 + 8 || std::memcmp(d + size - 8, kMagic, 8) != 0)
    return Status::InvalidArgument(name +
                                   ": truncated MCAP file (no MCAP magic at the end; "
                                   "was the recording interrupted? `mcap recover` repairs "
                                   "such files)");
  Parser p;
  p.name = name;
  p.topics = topics;
  p.fn = &fn;
  // Walk the top-level records, checking the data-section CRC at Data End.
  size_t at = 8;
  const size_t end = size - 8;
  bool footer = false, saw_data_end = false;
  while (at < end && !footer) {
    if (end - at < 9)
      return p.Bad(at, "truncated record header (" + std::to_string(end - at) +
                           " bytes before the end magic)");
    const uint8_t op = d[at];
    const uint64_t len = LoadLe<uint64_t>(d + at + 1);
    if (len > end - at - 9)
      return p.Bad(at, std::string(OpName(op)) + " record of " + std::to_string(len) +
                           " bytes is truncated (" + std::to_string(end - at - 9) +
                           " bytes before the end magic)");
    if (at == 8 && op != kHeader) return p.Bad(at, "the first record is not a Header");
    if (op == kDataEnd) saw_data_end = true;
    if (op == kFooter && !saw_data_end)
      return p.Bad(at,
                   "Footer without a Data End record before it (the data section must end "
                   "with one)");
    if (op == kDataEnd && len >= 4) {
      const uint32_t want = LoadLe<uint32_t>(d + at + 9);
      // The spec's data section starts after the leading magic; some writers include the magic.
      if (want != 0 && want != Crc32(d + 8, at - 8) && want != Crc32(d, at))
        return Status::Corruption(name + ": byte " + std::to_string(at) +
                                  ": data section CRC mismatch (Data End says " + Hex(want) +
                                  ", data CRC-32 is " + Hex(Crc32(d + 8, at - 8)) + ")");
    }
    if (op == kFooter && len >= 20) {
      // summary_crc covers the summary section (or nothing, without one) through the footer's
      // summary_offset_start field.
      const uint64_t summary_start = LoadLe<uint64_t>(d + at + 9);
      const uint32_t want = LoadLe<uint32_t>(d + at + 9 + 16);
      if (summary_start > at)
        return p.Bad(
            at, "Footer summary_start " + std::to_string(summary_start) + " lies past the footer");
      const size_t from = summary_start != 0 ? static_cast<size_t>(summary_start) : at;
      const uint32_t got = Crc32(d + from, at + 9 + 16 - from);
      if (want != 0 && got != want)
        return Status::Corruption(name + ": byte " + std::to_string(at) +
                                  ": summary CRC mismatch (Footer says " + Hex(want) +
                                  ", summary CRC-32 is " + Hex(got) + ")");
    }
    MAPKEEP_RETURN_IF_ERROR(p.Record(op, d + at + 9, static_cast<size_t>(len), at, false));
    at += 9 + static_cast<size_t>(len);
    if (op == kFooter) footer = true;
  }
  if (!footer) return p.Bad(at, "no Footer record before the end magic (truncated file)");
  if (at != end) return p.Bad(at, "bytes after the Footer record before the end magic");
  return Status::Ok();
}

Result<bag::Bag> ParseMcap(const uint8_t* d, size_t size, const std::string& name) {
  bag::Bag b;
  b.path = name;
  b.storage = "mcap";
  MAPKEEP_RETURN_IF_ERROR(ForEachMessage(d, size, name, &b.topics, [&](const bag::MessageView& m) {
    bag::Message msg;
    msg.topic = m.topic;
    msg.log_time_ns = m.log_time_ns;
    msg.data.assign(m.data, m.data + m.size);
    b.messages.push_back(std::move(msg));
    return Status::Ok();
  }));
  b.Finish();
  return b;
}

Result<bag::Bag> ReadMcap(const std::string& path) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  return ParseMcap(file.data(), file.size(), path);
}

namespace {

class McapSource : public bag::MessageSource {
 public:
  McapSource(std::string path, internal::MappedFile file)
      : path_(std::move(path)), file_(std::move(file)) {}
  Status Index() {
    return ForEachMessage(file_.data(), file_.size(), path_, &topics_,
                          [&](const bag::MessageView& m) {
                            ++topics_[m.topic].message_count;
                            return Status::Ok();
                          });
  }
  const std::string& path() const override { return path_; }
  const std::string& storage() const override { return storage_; }
  const std::vector<bag::Topic>& topics() const override { return topics_; }
  Status ForEach(const std::vector<bool>& wanted, const bag::MessageFn& fn) const override {
    std::vector<bag::Topic> again;
    return ForEachMessage(file_.data(), file_.size(), path_, &again,
                          [&](const bag::MessageView& m) {
                            if (m.topic < wanted.size() && wanted[m.topic]) return fn(m);
                            return Status::Ok();
                          });
  }

 private:
  std::string path_, storage_ = "mcap";
  internal::MappedFile file_;
  std::vector<bag::Topic> topics_;
};

}  // namespace

Result<std::unique_ptr<bag::MessageSource>> OpenMcapSource(const std::string& path) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  auto src = std::make_unique<McapSource>(path, std::move(file));
  MAPKEEP_RETURN_IF_ERROR(src->Index());
  return std::unique_ptr<bag::MessageSource>(std::move(src));
}

}  // namespace mapkeep::io::mcap
