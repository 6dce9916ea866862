// PCD v0.7 reader and writer (ascii, binary, binary_compressed) — the format of PCL's
// pcl::PCDReader/PCDWriter: a text header (FIELDS/SIZE/TYPE/COUNT/WIDTH/HEIGHT/VIEWPOINT/
// POINTS/DATA), then the data: ascii lines, row-major binary records, or
// uint32 compressed size, uint32 uncompressed size, LZF stream of the column-major records.

#include <algorithm>
#include <charconv>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>
#include <vector>

#include "core/io/cloud_io.h"
#include "core/io/io_internal.h"
#include "core/io/lzf.h"

namespace mapkeep::io {
namespace {

using internal::Column;
using internal::Scalar;
using internal::Target;
using internal::LoadLe;
using internal::StoreLe;

constexpr size_t kMaxHeaderBytes = 1 << 20;

struct PcdField {
  std::string name;
  size_t size = 0;
  char type = 0;
  size_t count = 1;
  Scalar scalar = Scalar::kF32;
  size_t offset = 0;  // within a record
};

struct PcdHeader {
  std::vector<PcdField> fields;
  size_t width = 0, height = 1, points = 0;
  size_t record_size = 0;
  PcdEncoding encoding = PcdEncoding::kBinary;
  size_t data_offset = 0;
};

Status Bad(const std::string& name, const std::string& what) {
  return Status::InvalidArgument(name + ": " + what);
}

Result<Scalar> ScalarFor(char type, size_t size, const std::string& field, const std::string& name) {
  if (type == 'F') {
    if (size == 4) return Scalar::kF32;
    if (size == 8) return Scalar::kF64;
  } else if (type == 'I' || type == 'U') {
    const bool u = type == 'U';
    switch (size) {
      case 1: return u ? Scalar::kU8 : Scalar::kI8;
      case 2: return u ? Scalar::kU16 : Scalar::kI16;
      case 4: return u ? Scalar::kU32 : Scalar::kI32;
      case 8: return u ? Scalar::kU64 : Scalar::kI64;
      default: break;
    }
  } else {
    return Bad(name, std::string("unknown TYPE '") + type + "' of field " + field +
                         " (expected F, I or U)");
  }
  return Bad(name, "SIZE " + std::to_string(size) + " is not valid for TYPE " + type +
                       " of field " + field);
}

Result<size_t> ParseCount(std::string_view tok, const std::string& key, const std::string& name) {
  int64_t v = 0;
  if (!internal::ParseInt64(tok, &v))
    return Bad(name, key + " '" + std::string(tok) + "' is not an integer");
  if (v < 0) return Bad(name, key + " is negative (" + std::string(tok) + ")");
  if (static_cast<uint64_t>(v) > (uint64_t{1} << 40))
    return Bad(name, key + " " + std::string(tok) + " is implausibly large");
  return static_cast<size_t>(v);
}

Result<PcdHeader> ParseHeader(const uint8_t* data, size_t size, const std::string& name) {
  PcdHeader h;
  std::vector<std::string_view> names, sizes, types, counts;
  bool have_width = false, have_points = false, have_data = false, have_fields = false;
  size_t pos = 0;
  size_t line_no = 0;
  while (pos < size && !have_data) {
    if (pos > kMaxHeaderBytes) return Bad(name, "no DATA line in the first 1 MiB (not a PCD file?)");
    size_t end = pos;
    while (end < size && data[end] != '\n') ++end;
    std::string_view line(reinterpret_cast<const char*>(data + pos), end - pos);
    ++line_no;
    pos = end < size ? end + 1 : end;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    auto toks = internal::SplitWs(line);
    if (toks.empty() || toks[0][0] == '#') continue;
    const std::string key(toks[0]);
    std::vector<std::string_view> args(toks.begin() + 1, toks.end());
    if (key == "VERSION" || key == "VIEWPOINT") {
      continue;
    } else if (key == "FIELDS" || key == "COLUMNS") {
      names = args;
      have_fields = true;
    } else if (key == "SIZE") {
      sizes = args;
    } else if (key == "TYPE") {
      types = args;
    } else if (key == "COUNT") {
      counts = args;
    } else if (key == "WIDTH" || key == "HEIGHT" || key == "POINTS") {
      if (args.size() != 1) return Bad(name, key + " needs one value");
      MAPKEEP_ASSIGN_OR_RETURN(const size_t v, ParseCount(args[0], key, name));
      if (key == "WIDTH") { h.width = v; have_width = true; }
      if (key == "HEIGHT") h.height = v;
      if (key == "POINTS") { h.points = v; have_points = true; }
    } else if (key == "DATA") {
      if (args.size() != 1) return Bad(name, "DATA needs one value");
      if (args[0] == "ascii") h.encoding = PcdEncoding::kAscii;
      else if (args[0] == "binary") h.encoding = PcdEncoding::kBinary;
      else if (args[0] == "binary_compressed") h.encoding = PcdEncoding::kBinaryCompressed;
      else return Bad(name, "unknown DATA encoding '" + std::string(args[0]) + "'");
      have_data = true;
      h.data_offset = pos;
    } else {
      return Bad(name, "header line " + std::to_string(line_no) + ": unknown key '" + key +
                           "' (not a PCD file?)");
    }
  }
  if (!have_data) return Bad(name, "missing DATA line (truncated header or not a PCD file)");
  if (!have_fields || names.empty()) return Bad(name, "missing FIELDS line");
  if (sizes.size() != names.size())
    return Bad(name, "SIZE has " + std::to_string(sizes.size()) + " entries, FIELDS has " +
                         std::to_string(names.size()));
  if (types.size() != names.size())
    return Bad(name, "TYPE has " + std::to_string(types.size()) + " entries, FIELDS has " +
                         std::to_string(names.size()));
  if (!counts.empty() && counts.size() != names.size())
    return Bad(name, "COUNT has " + std::to_string(counts.size()) + " entries, FIELDS has " +
                         std::to_string(names.size()));
  if (!have_width) return Bad(name, "missing WIDTH");
  if (h.height == 0 && h.width != 0) return Bad(name, "HEIGHT is 0");
  if (h.width != 0 && h.height > (uint64_t{1} << 40) / h.width)
    return Bad(name, "WIDTH x HEIGHT overflows");
  const size_t wh = h.width * h.height;
  if (!have_points) h.points = wh;
  if (h.points != wh)
    return Bad(name, "WIDTH x HEIGHT = " + std::to_string(h.width) + " x " +
                         std::to_string(h.height) + " = " + std::to_string(wh) +
                         " but POINTS is " + std::to_string(h.points));
  for (size_t k = 0; k < names.size(); ++k) {
    PcdField f;
    f.name = std::string(names[k]);
    MAPKEEP_ASSIGN_OR_RETURN(f.size, ParseCount(sizes[k], "SIZE of " + f.name, name));
    if (types[k].size() != 1) return Bad(name, "unknown TYPE '" + std::string(types[k]) +
                                                   "' of field " + f.name);
    f.type = types[k][0];
    if (!counts.empty()) {
      MAPKEEP_ASSIGN_OR_RETURN(f.count, ParseCount(counts[k], "COUNT of " + f.name, name));
      if (f.count == 0) return Bad(name, "COUNT of field " + f.name + " is 0");
      if (f.count > 65536) return Bad(name, "COUNT of field " + f.name + " is implausibly large");
    }
    MAPKEEP_ASSIGN_OR_RETURN(f.scalar, ScalarFor(f.type, f.size, f.name, name));
    f.offset = h.record_size;
    h.record_size += f.size * f.count;
    h.fields.push_back(std::move(f));
  }
  return h;
}

// Chooses the columns to decode: the first field per target, COUNT > 1 and '_' skipped.
std::vector<std::pair<size_t, Target>> MapFields(const PcdHeader& h, ReadReport* report,
                                                 std::vector<std::string>* warnings) {
  std::vector<std::pair<size_t, Target>> mapped;
  std::vector<bool> used(16, false);
  for (size_t k = 0; k < h.fields.size(); ++k) {
    const PcdField& f = h.fields[k];
    if (report) report->fields_in_file.push_back(f.name);
    Target t = f.name == "_" ? Target::kNone : internal::TargetForName(f.name);
    const size_t slot = t == Target::kClass ? static_cast<size_t>(Target::kLabel)
                                            : static_cast<size_t>(t);
    if (t != Target::kNone && f.count > 1) {
      warnings->push_back("field " + f.name + " has COUNT " + std::to_string(f.count) +
                          ", skipped");
      t = Target::kNone;
    }
    if (t != Target::kNone && used[slot]) t = Target::kNone;
    if (t == Target::kNone) {
      if (report && f.name != "_") report->skipped_fields.push_back(f.name);
      continue;
    }
    used[slot] = true;
    mapped.emplace_back(k, t);
  }
  return mapped;
}

Status CheckXyz(const std::vector<std::pair<size_t, Target>>& mapped, const std::string& name) {
  bool x = false, y = false, z = false;
  for (auto& [k, t] : mapped) {
    x |= t == Target::kX;
    y |= t == Target::kY;
    z |= t == Target::kZ;
  }
  if (!x || !y || !z) return Bad(name, "FIELDS lacks x, y or z");
  return Status::Ok();
}

Result<PointCloud> ParseAscii(const uint8_t* data, size_t size, const PcdHeader& h,
                              const std::vector<std::pair<size_t, Target>>& mapped,
                              const std::string& name) {
  // Token index of each field's first element.
  std::vector<size_t> first_token(h.fields.size());
  size_t tokens_per_line = 0;
  for (size_t k = 0; k < h.fields.size(); ++k) {
    first_token[k] = tokens_per_line;
    tokens_per_line += h.fields[k].count;
  }
  const size_t remaining = size - h.data_offset;
  // Each point needs at least tokens_per_line * 2 bytes; check before allocating.
  if (h.points > 0 && h.points > remaining / std::max<size_t>(1, tokens_per_line * 2 - 1) + 1)
    return Bad(name, "header says " + std::to_string(h.points) + " points but the data has only " +
                         std::to_string(remaining) + " bytes (truncated?)");
  PointCloud cloud(h.points);
  bool split_instance = false;
  bool has_instance_field = false;
  for (auto& [k, t] : mapped) has_instance_field |= t == Target::kInstance;
  for (auto& [k, t] : mapped) {
    internal::EnsureTarget(t, &cloud);
    if (t == Target::kLabel && h.fields[k].type != 'F' && h.fields[k].size >= 4 &&
        !has_instance_field) {
      internal::EnsureTarget(Target::kInstance, &cloud);
      split_instance = true;
    }
  }
  size_t pos = h.data_offset;
  size_t i = 0;
  size_t line_no = 0;
  std::vector<std::string_view> toks;
  while (pos < size && i < h.points) {
    size_t end = pos;
    while (end < size && data[end] != '\n') ++end;
    std::string_view line(reinterpret_cast<const char*>(data + pos), end - pos);
    pos = end < size ? end + 1 : end;
    ++line_no;
    internal::SplitWsInto(line, &toks);
    if (toks.empty()) continue;
    if (toks.size() != tokens_per_line)
      return Bad(name, "data line " + std::to_string(line_no) + " has " +
                           std::to_string(toks.size()) + " values, expected " +
                           std::to_string(tokens_per_line));
    for (auto& [k, t] : mapped) {
      double v = 0;
      const std::string_view tok = toks[first_token[k]];
      if (!internal::ParseDouble(tok, &v))
        return Bad(name, "data line " + std::to_string(line_no) + ": '" + std::string(tok) +
                             "' is not a number (field " + h.fields[k].name + ")");
      internal::StoreValue(t, i, v, h.fields[k].type != 'F' && h.fields[k].size == 8, &cloud);
    }
    ++i;
  }
  if (i < h.points)
    return Bad(name, "data has " + std::to_string(i) + " points, header says " +
                         std::to_string(h.points) + " (truncated?)");
  if (split_instance && std::all_of(cloud.instance.begin(), cloud.instance.end(),
                                    [](uint32_t v) { return v == 0; }))
    cloud.RemoveFields(static_cast<FieldMask>(Field::kInstance));
  return cloud;
}

}  // namespace

namespace internal {

Result<PointCloud> ParsePcdImpl(const uint8_t* data, size_t size, const std::string& name,
                                ReadReport* report, const DecodeOptions& opts) {
  MAPKEEP_ASSIGN_OR_RETURN(PcdHeader h, ParseHeader(data, size, name));
  std::vector<std::string> warnings;
  ReadReport local;
  ReadReport* rep = report ? report : &local;
  *rep = ReadReport{};
  const auto mapped = MapFields(h, rep, &warnings);
  MAPKEEP_RETURN_IF_ERROR(CheckXyz(mapped, name));
  const size_t n = h.points;
  PointCloud cloud;
  if (h.encoding == PcdEncoding::kAscii) {
    MAPKEEP_ASSIGN_OR_RETURN(cloud, ParseAscii(data, size, h, mapped, name));
  } else {
    const size_t remaining = size - h.data_offset;
    if (h.record_size != 0 && n > SIZE_MAX / h.record_size)
      return Bad(name, "header size " + std::to_string(n) + " points x " +
                           std::to_string(h.record_size) + " bytes overflows");
    const size_t needed = n * h.record_size;
    std::vector<Column> columns;
    const uint8_t* base = data + h.data_offset;
    std::vector<uint8_t> decompressed;
    if (h.encoding == PcdEncoding::kBinary) {
      if (remaining < needed)
        return Bad(name, "truncated: binary data has " + std::to_string(remaining) +
                             " bytes, header needs " + std::to_string(needed) + " (" +
                             std::to_string(n) + " points x " + std::to_string(h.record_size) +
                             " bytes)");
      if (remaining > needed)
        warnings.push_back(std::to_string(remaining - needed) +
                           " bytes after the last point ignored");
      for (auto& [k, t] : mapped)
        columns.push_back({t, h.fields[k].scalar, h.fields[k].offset, h.record_size, false});
    } else {
      if (remaining < 8)
        return Bad(name, "truncated: binary_compressed data lacks its 8-byte size header");
      const uint32_t csize = LoadLe<uint32_t>(base);
      const uint32_t usize = LoadLe<uint32_t>(base + 4);
      if (usize != needed)
        return Bad(name, "binary_compressed uncompressed size is " + std::to_string(usize) +
                             " bytes, header needs " + std::to_string(needed) + " (" +
                             std::to_string(n) + " points x " + std::to_string(h.record_size) +
                             " bytes)");
      if (csize > remaining - 8)
        return Bad(name, "truncated: compressed size is " + std::to_string(csize) +
                             " bytes, only " + std::to_string(remaining - 8) + " follow");
      AllocateUninit(&decompressed, needed);
      if (needed > 0 || csize > 0)
        MAPKEEP_RETURN_IF_ERROR(LzfDecompress(base + 8, csize, decompressed.data(), needed, name));
      base = decompressed.data();
      for (auto& [k, t] : mapped)
        columns.push_back({t, h.fields[k].scalar, n * h.fields[k].offset,
                           h.fields[k].size * h.fields[k].count, false});
    }
    AllocateUninit(&cloud.points, n);
    DecodeColumns(base, n, columns, &cloud);
  }
  if (h.height > 1 && h.width > 0) rep->warnings.push_back("organised cloud " +
      std::to_string(h.width) + " x " + std::to_string(h.height) + " flattened");
  for (auto& w : warnings) rep->warnings.push_back(std::move(w));
  FinishCloud(&cloud, rep, opts);
  return cloud;
}

}  // namespace internal

Result<PointCloud> ParsePcd(const uint8_t* data, size_t size, const std::string& name,
                            ReadReport* report) {
  return internal::ParsePcdImpl(data, size, name, report, {});
}

Result<PointCloud> ReadPcd(const std::string& path, ReadReport* report) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  return internal::ParsePcdImpl(file.data(), file.size(), path, report, {});
}

Status WritePcd(const std::string& path, const PointCloud& cloud, PcdEncoding encoding) {
  const std::string problem = cloud.Validate();
  if (!problem.empty()) return Status::InvalidArgument(path + ": cloud is inconsistent: " + problem);
  const auto fields = internal::OutFieldsFor(cloud);
  const size_t n = cloud.size();
  std::string header = "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS";
  for (const auto& f : fields) {
    header += ' ';
    header += f.name;
  }
  header += "\nSIZE";
  for (const auto& f : fields) {
    header += ' ';
    header += std::to_string(internal::ScalarSize(f.type));
  }
  header += "\nTYPE";
  for (const auto& f : fields)
    header += f.type == Scalar::kF32 || f.type == Scalar::kF64 ? " F"
              : (f.type == Scalar::kI8 || f.type == Scalar::kI16 || f.type == Scalar::kI32 ||
                 f.type == Scalar::kI64) ? " I" : " U";
  header += "\nCOUNT";
  for (size_t k = 0; k < fields.size(); ++k) header += " 1";
  header += "\nWIDTH " + std::to_string(n) + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " +
            std::to_string(n) + "\nDATA ";
  header += encoding == PcdEncoding::kAscii ? "ascii\n"
            : encoding == PcdEncoding::kBinary ? "binary\n" : "binary_compressed\n";
  std::vector<uint8_t> out;
  if (encoding == PcdEncoding::kAscii) {
    std::string text = header;
    text.reserve(header.size() + n * fields.size() * 12);
    for (size_t i = 0; i < n; ++i) {
      for (size_t k = 0; k < fields.size(); ++k) {
        if (k) text += ' ';
        internal::AppendAscii(cloud, fields[k], i, &text);
      }
      text += '\n';
    }
    return WriteFileAtomic(path, text.data(), text.size());
  }
  const size_t rs = internal::RecordSize(fields);
  if (encoding == PcdEncoding::kBinary) {
    internal::AllocateUninit(&out, header.size() + n * rs);
    std::memcpy(out.data(), header.data(), header.size());
    internal::PackRecords(cloud, fields, out.data() + header.size(), false);
  } else {
    std::vector<uint8_t> cols;
    internal::AllocateUninit(&cols, n * rs);
    internal::PackColumnMajor(cloud, fields, cols.data());
    const std::vector<uint8_t> z = LzfCompress(cols.data(), cols.size());
    if (z.size() > UINT32_MAX || cols.size() > UINT32_MAX)
      return Status::ResourceExhausted(path + ": too large for binary_compressed (4 GiB limit)");
    internal::AllocateUninit(&out, header.size() + 8 + z.size());
    std::memcpy(out.data(), header.data(), header.size());
    StoreLe<uint32_t>(out.data() + header.size(), static_cast<uint32_t>(z.size()));
    StoreLe<uint32_t>(out.data() + header.size() + 4, static_cast<uint32_t>(cols.size()));
    if (!z.empty()) std::memcpy(out.data() + header.size() + 8, z.data(), z.size());
  }
  return WriteFileAtomic(path, out.data(), out.size());
}

}  // namespace mapkeep::io
