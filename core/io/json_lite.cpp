#include "core/io/json_lite.h"

#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>

namespace mapkeep::io::json {
namespace {

class Parser {
 public:
  Parser(std::string_view text, const std::string& name, size_t max_depth)
      : s_(text), name_(name), max_depth_(max_depth) {}

  Result<Value> Run() {
    Value v;
    SkipWs();
    Status st = ParseValue(&v, 0);
    if (!st.ok()) return st;
    SkipWs();
    if (pos_ != s_.size()) return Error("unexpected characters after the JSON value");
    return v;
  }

 private:
  Status Error(const std::string& what) const {
    return Status::InvalidArgument(name_ + ": byte " + std::to_string(pos_) + ": " + what);
  }
  void SkipWs() {
    while (pos_ < s_.size() &&
           (s_[pos_] == ' ' || s_[pos_] == '\t' || s_[pos_] == '\n' || s_[pos_] == '\r'))
      ++pos_;
  }
  bool Consume(std::string_view lit) {
    if (s_.substr(pos_, lit.size()) == lit) {
      pos_ += lit.size();
      return true;
    }
    return false;
  }

  Status ParseValue(Value* v, size_t depth) {
    if (depth > max_depth_) return Error("nesting deeper than " + std::to_string(max_depth_));
    if (pos_ >= s_.size()) return Error("unexpected end of input, expected a value");
    v->begin = pos_;
    const char c = s_[pos_];
    Status st;
    if (c == '{') st = ParseObject(v, depth);
    else if (c == '[') st = ParseArray(v, depth);
    else if (c == '"') { v->type = Type::kString; st = ParseString(&v->string); }
    else if (c == 't') { if (!Consume("true")) return Error("invalid literal"); v->type = Type::kBool; v->boolean = true; }
    else if (c == 'f') { if (!Consume("false")) return Error("invalid literal"); v->type = Type::kBool; }
    else if (c == 'n') { if (!Consume("null")) return Error("invalid literal"); v->type = Type::kNull; }
    else if (c == '-' || (c >= '0' && c <= '9')) st = ParseNumber(v);
    else return Error(std::string("unexpected character '") + (c >= 32 && c < 127 ? std::string(1, c) : "?") + "'");
    if (!st.ok()) return st;
    v->end = pos_;
    return Status::Ok();
  }

  Status ParseObject(Value* v, size_t depth) {
    v->type = Type::kObject;
    ++pos_;
    SkipWs();
    if (pos_ < s_.size() && s_[pos_] == '}') { ++pos_; return Status::Ok(); }
    while (true) {
      SkipWs();
      if (pos_ >= s_.size() || s_[pos_] != '"') return Error("expected a string key in object");
      std::string key;
      MAPKEEP_RETURN_IF_ERROR(ParseString(&key));
      SkipWs();
      if (pos_ >= s_.size() || s_[pos_] != ':') return Error("expected ':' after object key");
      ++pos_;
      SkipWs();
      Value item;
      MAPKEEP_RETURN_IF_ERROR(ParseValue(&item, depth + 1));
      v->members.emplace_back(std::move(key), std::move(item));
      SkipWs();
      if (pos_ >= s_.size()) return Error("unexpected end of input in object");
      if (s_[pos_] == ',') { ++pos_; continue; }
      if (s_[pos_] == '}') { ++pos_; return Status::Ok(); }
      return Error("expected ',' or '}' in object");
    }
  }

  Status ParseArray(Value* v, size_t depth) {
    v->type = Type::kArray;
    ++pos_;
    SkipWs();
    if (pos_ < s_.size() && s_[pos_] == ']') { ++pos_; return Status::Ok(); }
    while (true) {
      SkipWs();
      Value item;
      MAPKEEP_RETURN_IF_ERROR(ParseValue(&item, depth + 1));
      v->items.push_back(std::move(item));
      SkipWs();
      if (pos_ >= s_.size()) return Error("unexpected end of input in array");
      if (s_[pos_] == ',') { ++pos_; continue; }
      if (s_[pos_] == ']') { ++pos_; return Status::Ok(); }
      return Error("expected ',' or ']' in array");
    }
  }

  static void AppendUtf8(uint32_t cp, std::string* out) {
    if (cp < 0x80) {
      out->push_back(static_cast<char>(cp));
    } else if (cp < 0x800) {
      out->push_back(static_cast<char>(0xC0 | (cp >> 6)));
      out->push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    } else if (cp < 0x10000) {
      out->push_back(static_cast<char>(0xE0 | (cp >> 12)));
      out->push_back(static_cast<char>(0x80 | ((cp >> 6) & 0x3F)));
      out->push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    } else {
      out->push_back(static_cast<char>(0xF0 | (cp >> 18)));
      out->push_back(static_cast<char>(0x80 | ((cp >> 12) & 0x3F)));
      out->push_back(static_cast<char>(0x80 | ((cp >> 6) & 0x3F)));
      out->push_back(static_cast<char>(0x80 | (cp & 0x3F)));
    }
  }

  bool Hex4(uint32_t* out) {
    if (s_.size() - pos_ < 4) return false;
    uint32_t v = 0;
    for (int k = 0; k < 4; ++k) {
      const char c = s_[pos_ + k];
      v <<= 4;
      if (c >= '0' && c <= '9') v |= c - '0';
      else if (c >= 'a' && c <= 'f') v |= c - 'a' + 10;
      else if (c >= 'A' && c <= 'F') v |= c - 'A' + 10;
      else return false;
    }
    pos_ += 4;
    *out = v;
    return true;
  }

  Status ParseString(std::string* out) {
    ++pos_;  // opening quote
    while (true) {
      if (pos_ >= s_.size()) return Error("unterminated string");
      const char c = s_[pos_];
      if (c == '"') { ++pos_; return Status::Ok(); }
      if (static_cast<unsigned char>(c) < 0x20) return Error("control character in string");
      if (c != '\\') { out->push_back(c); ++pos_; continue; }
      ++pos_;
      if (pos_ >= s_.size()) return Error("unterminated escape");
      const char e = s_[pos_++];
      switch (e) {
        case '"': out->push_back('"'); break;
        case '\\': out->push_back('\\'); break;
        case '/': out->push_back('/'); break;
        case 'b': out->push_back('\b'); break;
        case 'f': out->push_back('\f'); break;
        case 'n': out->push_back('\n'); break;
        case 'r': out->push_back('\r'); break;
        case 't': out->push_back('\t'); break;
        case 'u': {
          uint32_t cp = 0;
          if (!Hex4(&cp)) return Error("invalid \\u escape");
          if (cp >= 0xD800 && cp < 0xDC00) {
            uint32_t lo = 0;
            if (!Consume("\\u") || !Hex4(&lo) || lo < 0xDC00 || lo > 0xDFFF)
              return Error("unpaired UTF-16 surrogate in \\u escape");
            cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
          } else if (cp >= 0xDC00 && cp <= 0xDFFF) {
            return Error("unpaired UTF-16 surrogate in \\u escape");
          }
          AppendUtf8(cp, out);
          break;
        }
        default: --pos_; return Error("invalid escape character");
      }
    }
  }

  Status ParseNumber(Value* v) {
    const size_t start = pos_;
    if (s_[pos_] == '-') ++pos_;
    auto digits = [&] {
      const size_t b = pos_;
      while (pos_ < s_.size() && s_[pos_] >= '0' && s_[pos_] <= '9') ++pos_;
      return pos_ - b;
    };
    if (pos_ < s_.size() && s_[pos_] == '0') {
      ++pos_;
    } else if (digits() == 0) {
      return Error("invalid number");
    }
    if (pos_ < s_.size() && s_[pos_] == '.') {
      ++pos_;
      if (digits() == 0) return Error("invalid number: no digits after '.'");
    }
    if (pos_ < s_.size() && (s_[pos_] == 'e' || s_[pos_] == 'E')) {
      ++pos_;
      if (pos_ < s_.size() && (s_[pos_] == '+' || s_[pos_] == '-')) ++pos_;
      if (digits() == 0) return Error("invalid number: no digits in exponent");
    }
    double d = 0;
    const auto r = std::from_chars(s_.data() + start, s_.data() + pos_, d);
    if (r.ec == std::errc::result_out_of_range) {
      pos_ = start;
      return Error("number out of range");
    }
    if (r.ec != std::errc() || r.ptr != s_.data() + pos_) {
      pos_ = start;
      return Error("invalid number");
    }
    v->type = Type::kNumber;
    v->number = d;
    return Status::Ok();
  }

  std::string_view s_;
  const std::string& name_;
  size_t max_depth_;
  size_t pos_ = 0;
};

void SerializeTo(const Value& v, int indent, int level, std::string* out) {
  auto newline = [&](int l) {
    if (indent < 0) return;
    out->push_back('\n');
    out->append(static_cast<size_t>(indent * l), ' ');
  };
  switch (v.type) {
    case Type::kNull: *out += "null"; break;
    case Type::kBool: *out += v.boolean ? "true" : "false"; break;
    case Type::kNumber: *out += FormatNumber(v.number); break;
    case Type::kString: *out += Quote(v.string); break;
    case Type::kArray:
      if (v.items.empty()) { *out += "[]"; break; }
      out->push_back('[');
      for (size_t i = 0; i < v.items.size(); ++i) {
        if (i) out->push_back(',');
        newline(level + 1);
        SerializeTo(v.items[i], indent, level + 1, out);
      }
      newline(level);
      out->push_back(']');
      break;
    case Type::kObject:
      if (v.members.empty()) { *out += "{}"; break; }
      out->push_back('{');
      for (size_t i = 0; i < v.members.size(); ++i) {
        if (i) out->push_back(',');
        newline(level + 1);
        *out += Quote(v.members[i].first);
        *out += indent < 0 ? ":" : ": ";
        SerializeTo(v.members[i].second, indent, level + 1, out);
      }
      newline(level);
      out->push_back('}');
      break;
  }
}

}  // namespace

const Value* Value::Find(std::string_view key) const {
  if (type != Type::kObject) return nullptr;
  for (const auto& [k, v] : members)
    if (k == key) return &v;
  return nullptr;
}

Value Value::Bool(bool b) { Value v; v.type = Type::kBool; v.boolean = b; return v; }
Value Value::Number(double d) { Value v; v.type = Type::kNumber; v.number = d; return v; }
Value Value::String(std::string s) { Value v; v.type = Type::kString; v.string = std::move(s); return v; }
Value Value::Array(std::vector<Value> items) { Value v; v.type = Type::kArray; v.items = std::move(items); return v; }
Value Value::Object(std::vector<std::pair<std::string, Value>> members) {
  Value v;
  v.type = Type::kObject;
  v.members = std::move(members);
  return v;
}

Result<Value> Parse(std::string_view text, const std::string& name, size_t max_depth) {
  return Parser(text, name, max_depth).Run();
}

std::string Quote(std::string_view s) {
  std::string out = "\"";
  for (const char c : s) {
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\r': out += "\\r"; break;
      case '\t': out += "\\t"; break;
      case '\b': out += "\\b"; break;
      case '\f': out += "\\f"; break;
      default:
        if (static_cast<unsigned char>(c) < 0x20) {
          char buf[8];
          std::snprintf(buf, sizeof(buf), "\\u%04x", static_cast<unsigned>(c));
          out += buf;
        } else {
          out.push_back(c);
        }
    }
  }
  out.push_back('"');
  return out;
}

std::string FormatNumber(double d) {
  if (!std::isfinite(d)) return "null";
  char buf[64];
  if (d == std::floor(d) && std::fabs(d) < 1e15) {
    const auto r = std::to_chars(buf, buf + sizeof(buf), static_cast<int64_t>(d));
    return std::string(buf, r.ptr);
  }
  const auto r = std::to_chars(buf, buf + sizeof(buf), d);
  return std::string(buf, r.ptr);
}

std::string Serialize(const Value& v, int indent) {
  std::string out;
  SerializeTo(v, indent, 0, &out);
  return out;
}

}  // namespace mapkeep::io::json
