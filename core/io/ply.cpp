// PLY reader and writer: ascii, binary_little_endian, binary_big_endian; the "vertex" element
// is read (any property order and type), every other element (faces, edges, ...) is skipped.

#include <algorithm>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include "core/io/cloud_io.h"
#include "core/io/io_internal.h"

namespace mapkeep::io {
namespace {

using internal::Column;
using internal::Scalar;
using internal::Target;

constexpr size_t kMaxHeaderBytes = 1 << 20;

enum class PlyFormat { kAscii, kLittle, kBig };

struct PlyProperty {
  std::string name;
  Scalar type = Scalar::kF32;
  bool is_list = false;
  Scalar count_type = Scalar::kU8;
  size_t offset = 0;
};

struct PlyElement {
  std::string name;
  size_t count = 0;
  std::vector<PlyProperty> props;
  bool has_list = false;
  size_t record_size = 0;  // when !has_list
};

struct PlyHeader {
  PlyFormat format = PlyFormat::kAscii;
  std::vector<PlyElement> elements;
  size_t data_offset = 0;
};

Status Bad(const std::string& name, const std::string& what) {
  return Status::InvalidArgument(name + ": " + what);
}

bool PlyScalar(std::string_view t, Scalar* s) {
  if (t == "char" || t == "int8") *s = Scalar::kI8;
  else if (t == "uchar" || t == "uint8") *s = Scalar::kU8;
  else if (t == "short" || t == "int16") *s = Scalar::kI16;
  else if (t == "ushort" || t == "uint16") *s = Scalar::kU16;
  else if (t == "int" || t == "int32") *s = Scalar::kI32;
  else if (t == "uint" || t == "uint32") *s = Scalar::kU32;
  else if (t == "float" || t == "float32") *s = Scalar::kF32;
  else if (t == "double" || t == "float64") *s = Scalar::kF64;
  else if (t == "int64") *s = Scalar::kI64;
  else if (t == "uint64") *s = Scalar::kU64;
  else return false;
  return true;
}

const char* PlyTypeName(Scalar s) {
  switch (s) {
    case Scalar::kI8: return "char";
    case Scalar::kU8: return "uchar";
    case Scalar::kI16: return "short";
    case Scalar::kU16: return "ushort";
    case Scalar::kI32: return "int";
    case Scalar::kU32: return "uint";
    case Scalar::kF32: return "float";
    case Scalar::kF64: return "double";
    case Scalar::kI64: return "int64";
    case Scalar::kU64: return "uint64";
  }
  return "float";
}

Result<PlyHeader> ParseHeader(const uint8_t* data, size_t size, const std::string& name) {
  PlyHeader h;
  size_t pos = 0;
  size_t line_no = 0;
  bool have_format = false, have_end = false;
  while (pos < size) {
    if (pos > kMaxHeaderBytes) return Bad(name, "no end_header in the first 1 MiB");
    size_t end = pos;
    while (end < size && data[end] != '\n') ++end;
    std::string_view line(reinterpret_cast<const char*>(data + pos), end - pos);
    pos = end < size ? end + 1 : end;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (line_no == 1) {
      if (line != "ply") return Bad(name, "not a PLY file (first line is not 'ply')");
      continue;
    }
    auto toks = internal::SplitWs(line);
    if (toks.empty()) continue;
    const std::string ln = " (header line " + std::to_string(line_no) + ")";
    if (toks[0] == "comment" || toks[0] == "obj_info") continue;
    if (toks[0] == "format") {
      if (toks.size() < 2) return Bad(name, "format line without a format" + ln);
      if (toks[1] == "ascii") h.format = PlyFormat::kAscii;
      else if (toks[1] == "binary_little_endian") h.format = PlyFormat::kLittle;
      else if (toks[1] == "binary_big_endian") h.format = PlyFormat::kBig;
      else return Bad(name, "unknown format '" + std::string(toks[1]) + "'" + ln);
      have_format = true;
    } else if (toks[0] == "element") {
      if (toks.size() != 3) return Bad(name, "element line needs a name and a count" + ln);
      int64_t count = 0;
      if (!internal::ParseInt64(toks[2], &count) || count < 0 || count > (int64_t{1} << 40))
        return Bad(name, "element " + std::string(toks[1]) + " has an invalid count '" +
                             std::string(toks[2]) + "'" + ln);
      PlyElement e;
      e.name = std::string(toks[1]);
      e.count = static_cast<size_t>(count);
      h.elements.push_back(std::move(e));
    } else if (toks[0] == "property") {
      if (h.elements.empty()) return Bad(name, "property before any element" + ln);
      PlyElement& e = h.elements.back();
      PlyProperty p;
      if (toks.size() >= 2 && toks[1] == "list") {
        if (toks.size() != 5) return Bad(name, "list property needs two types and a name" + ln);
        if (!PlyScalar(toks[2], &p.count_type) || !PlyScalar(toks[3], &p.type))
          return Bad(name, "unknown property type in '" + std::string(line) + "'" + ln);
        if (!internal::ScalarIsInteger(p.count_type))
          return Bad(name, "list count type must be an integer" + ln);
        p.is_list = true;
        p.name = std::string(toks[4]);
        e.has_list = true;
      } else {
        if (toks.size() != 3) return Bad(name, "property line needs a type and a name" + ln);
        if (!PlyScalar(toks[1], &p.type))
          return Bad(name, "unknown property type '" + std::string(toks[1]) + "' of " +
                               std::string(toks[2]) + ln);
        p.name = std::string(toks[2]);
        p.offset = e.record_size;
        e.record_size += internal::ScalarSize(p.type);
      }
      e.props.push_back(std::move(p));
    } else if (toks[0] == "end_header") {
      have_end = true;
      break;
    } else {
      return Bad(name, "unknown header keyword '" + std::string(toks[0]) + "'" + ln);
    }
  }
  if (!have_end) return Bad(name, "missing end_header (truncated header?)");
  if (!have_format) return Bad(name, "missing format line");
  h.data_offset = pos;
  return h;
}

// Reads an integer list count at p (bounds checked by the caller).
size_t ListCount(const uint8_t* p, Scalar t, bool big) {
  uint64_t v = 0;
  const size_t s = internal::ScalarSize(t);
  for (size_t k = 0; k < s; ++k) v |= uint64_t{p[big ? s - 1 - k : k]} << (8 * k);
  if ((t == Scalar::kI8 || t == Scalar::kI16 || t == Scalar::kI32 || t == Scalar::kI64) &&
      (v >> (8 * s - 1)) & 1)
    return SIZE_MAX;  // negative
  return static_cast<size_t>(v);
}

// Skips a binary element; returns the new position or an error.
Result<size_t> SkipBinaryElement(const uint8_t* data, size_t size, size_t pos, const PlyElement& e,
                                 bool big, const std::string& name) {
  if (!e.has_list) {
    if (e.record_size != 0 && e.count > SIZE_MAX / e.record_size)
      return Bad(name, "element " + e.name + " size overflows");
    const size_t bytes = e.count * e.record_size;
    if (bytes > size - pos)
      return Bad(name, "truncated: element " + e.name + " needs " + std::to_string(bytes) +
                           " bytes, " + std::to_string(size - pos) + " remain");
    return pos + bytes;
  }
  for (size_t r = 0; r < e.count; ++r) {
    for (const PlyProperty& p : e.props) {
      if (!p.is_list) {
        const size_t s = internal::ScalarSize(p.type);
        if (s > size - pos) return Bad(name, "truncated in element " + e.name);
        pos += s;
        continue;
      }
      const size_t cs = internal::ScalarSize(p.count_type);
      if (cs > size - pos) return Bad(name, "truncated in element " + e.name);
      const size_t count = ListCount(data + pos, p.count_type, big);
      pos += cs;
      const size_t is = internal::ScalarSize(p.type);
      if (count == SIZE_MAX || count > (size - pos) / is)
        return Bad(name, "truncated or corrupt list in element " + e.name + " record " +
                             std::to_string(r));
      pos += count * is;
    }
  }
  return pos;
}

}  // namespace

namespace internal {

Result<PointCloud> ParsePlyImpl(const uint8_t* data, size_t size, const std::string& name,
                                ReadReport* report, const DecodeOptions& opts) {
  MAPKEEP_ASSIGN_OR_RETURN(PlyHeader h, ParseHeader(data, size, name));
  ReadReport local;
  ReadReport* rep = report ? report : &local;
  *rep = ReadReport{};
  size_t vi = h.elements.size();
  for (size_t k = 0; k < h.elements.size(); ++k)
    if (h.elements[k].name == "vertex") { vi = k; break; }
  if (vi == h.elements.size()) return Bad(name, "no 'vertex' element");
  const PlyElement& ve = h.elements[vi];
  if (ve.has_list) return Status::Unsupported(name + ": vertex element has a list property");
  // Map properties: first per target wins.
  std::vector<std::pair<size_t, Target>> mapped;
  std::vector<bool> used(16, false);
  bool has_instance = false;
  for (size_t k = 0; k < ve.props.size(); ++k) {
    const PlyProperty& p = ve.props[k];
    rep->fields_in_file.push_back(p.name);
    Target t = TargetForName(p.name);
    const size_t slot = t == Target::kClass ? size_t(Target::kLabel) : size_t(t);
    if (t == Target::kNone || used[slot]) {
      rep->skipped_fields.push_back(p.name);
      continue;
    }
    used[slot] = true;
    has_instance |= t == Target::kInstance;
    mapped.emplace_back(k, t);
  }
  if (!used[size_t(Target::kX)] || !used[size_t(Target::kY)] || !used[size_t(Target::kZ)])
    return Bad(name, "vertex element lacks x, y or z");
  const size_t n = ve.count;
  PointCloud cloud;
  const bool big = h.format == PlyFormat::kBig;
  if (h.format != PlyFormat::kAscii) {
    size_t pos = h.data_offset;
    for (size_t k = 0; k < vi; ++k) {
      MAPKEEP_ASSIGN_OR_RETURN(pos, SkipBinaryElement(data, size, pos, h.elements[k], big, name));
    }
    if (ve.record_size != 0 && n > SIZE_MAX / ve.record_size)
      return Bad(name, "vertex element size overflows");
    const size_t needed = n * ve.record_size;
    if (needed > size - pos)
      return Bad(name, "truncated: vertex data needs " + std::to_string(needed) + " bytes (" +
                           std::to_string(n) + " x " + std::to_string(ve.record_size) + "), " +
                           std::to_string(size - pos) + " remain");
    std::vector<Column> columns;
    for (auto& [k, t] : mapped)
      columns.push_back({t, ve.props[k].type, ve.props[k].offset, ve.record_size, big});
    AllocateUninit(&cloud.points, n);
    DecodeColumns(data + pos, n, columns, &cloud);
    pos += needed;
    // Later elements are skipped; check they fit so a truncated file is not silently accepted.
    for (size_t k = vi + 1; k < h.elements.size(); ++k) {
      auto r = SkipBinaryElement(data, size, pos, h.elements[k], big, name);
      if (!r.ok()) {
        rep->warnings.push_back("element " + h.elements[k].name + " after the vertices is "
                                "truncated (ignored)");
        break;
      }
      pos = *r;
    }
  } else {
    size_t pos = h.data_offset;
    size_t line_no = 0;
    auto next_line = [&](std::string_view* line) {
      while (pos < size) {
        size_t end = pos;
        while (end < size && data[end] != '\n') ++end;
        *line = std::string_view(reinterpret_cast<const char*>(data + pos), end - pos);
        pos = end < size ? end + 1 : end;
        ++line_no;
        for (const char ch : *line)
          if (ch != ' ' && ch != '\t' && ch != '\r') return true;
      }
      return false;
    };
    std::string_view line;
    for (size_t k = 0; k < vi; ++k)
      for (size_t r = 0; r < h.elements[k].count; ++r)
        if (!next_line(&line))
          return Bad(name, "truncated: element " + h.elements[k].name + " ends early");
    if (n > (size - pos) / 2 + 1)
      return Bad(name, "header says " + std::to_string(n) + " vertices but only " +
                           std::to_string(size - pos) + " bytes follow (truncated?)");
    AllocateUninit(&cloud.points, n);
    bool split = false;
    for (auto& [k, t] : mapped) {
      EnsureTarget(t, &cloud);
      if (t == Target::kLabel && ScalarIsInteger(ve.props[k].type) &&
          ScalarSize(ve.props[k].type) >= 4 && !has_instance) {
        EnsureTarget(Target::kInstance, &cloud);
        split = true;
      }
    }
    std::vector<std::string_view> toks;
    for (size_t i = 0; i < n; ++i) {
      if (!next_line(&line))
        return Bad(name, "truncated: " + std::to_string(i) + " of " + std::to_string(n) +
                             " vertices present");
      internal::SplitWsInto(line, &toks);
      if (toks.size() != ve.props.size())
        return Bad(name, "line " + std::to_string(line_no) + " has " + std::to_string(toks.size()) +
                             " values, vertex has " + std::to_string(ve.props.size()) +
                             " properties");
      for (auto& [k, t] : mapped) {
        double v = 0;
        if (!internal::ParseDouble(toks[k], &v))
          return Bad(name, "line " + std::to_string(line_no) + ": '" + std::string(toks[k]) +
                               "' is not a number");
        const Scalar st = ve.props[k].type;
        StoreValue(t, i, v, st == Scalar::kI64 || st == Scalar::kU64, &cloud);
      }
    }
    if (split && std::all_of(cloud.instance.begin(), cloud.instance.end(),
                             [](uint32_t v) { return v == 0; }))
      cloud.RemoveFields(static_cast<FieldMask>(Field::kInstance));
  }
  FinishCloud(&cloud, rep, opts);
  return cloud;
}

}  // namespace internal

Result<PointCloud> ParsePly(const uint8_t* data, size_t size, const std::string& name,
                            ReadReport* report) {
  return internal::ParsePlyImpl(data, size, name, report, {});
}

Result<PointCloud> ReadPly(const std::string& path, ReadReport* report) {
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  return internal::ParsePlyImpl(file.data(), file.size(), path, report, {});
}

Status WritePly(const std::string& path, const PointCloud& cloud, bool binary) {
  const std::string problem = cloud.Validate();
  if (!problem.empty()) return Status::InvalidArgument(path + ": cloud is inconsistent: " + problem);
  const auto fields = internal::OutFieldsFor(cloud);
  const size_t n = cloud.size();
  std::string header = std::string("ply\nformat ") +
                       (binary ? "binary_little_endian" : "ascii") +
                       " 1.0\ncomment written by mapkeep\nelement vertex " + std::to_string(n) +
                       "\n";
  for (const auto& f : fields) header += std::string("property ") + PlyTypeName(f.type) + " " + f.name + "\n";
  header += "end_header\n";
  if (!binary) {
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
  std::vector<uint8_t> out;
  internal::AllocateUninit(&out, header.size() + n * rs);
  std::memcpy(out.data(), header.data(), header.size());
  internal::PackRecords(cloud, fields, out.data() + header.size(), false);
  return WriteFileAtomic(path, out.data(), out.size());
}

}  // namespace mapkeep::io
