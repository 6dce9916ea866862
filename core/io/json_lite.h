#pragma once
// A small JSON reader/writer for core (which may not use nlohmann). RFC 8259 grammar; never
// crashes on garbage: input is bounds-checked, nesting is depth-limited, and errors name the
// source and the byte offset ("session.json: byte 17: expected ':' after object key").

#include <cstddef>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "core/common/status.h"

namespace mapkeep::io::json {

enum class Type { kNull, kBool, kNumber, kString, kArray, kObject };

struct Value {
  Type type = Type::kNull;
  bool boolean = false;
  double number = 0.0;
  std::string string;
  std::vector<Value> items;                              // kArray
  std::vector<std::pair<std::string, Value>> members;    // kObject, in file order
  size_t begin = 0, end = 0;                             // byte range in the parsed text

  bool is_null() const { return type == Type::kNull; }
  bool is_object() const { return type == Type::kObject; }
  bool is_array() const { return type == Type::kArray; }
  bool is_string() const { return type == Type::kString; }
  bool is_number() const { return type == Type::kNumber; }
  /// The member `key` of an object (first if repeated), or nullptr.
  const Value* Find(std::string_view key) const;

  static Value Null() { return {}; }
  static Value Bool(bool b);
  static Value Number(double d);
  static Value String(std::string s);
  static Value Array(std::vector<Value> items = {});
  static Value Object(std::vector<std::pair<std::string, Value>> members = {});
};

inline constexpr size_t kDefaultMaxDepth = 64;

/// Parses one JSON document (surrounding whitespace allowed, nothing else).
Result<Value> Parse(std::string_view text, const std::string& name,
                    size_t max_depth = kDefaultMaxDepth);

/// Serializes; indent < 0 gives one line. Non-finite numbers become null.
std::string Serialize(const Value& v, int indent = -1);
/// A quoted, escaped JSON string.
std::string Quote(std::string_view s);
/// Shortest round-trip text of a number (integers without exponent or ".0").
std::string FormatNumber(double d);

}  // namespace mapkeep::io::json
