#pragma once
// Status and Result<T>: how fallible calls in mapkeep report failure. core never throws or
// logs; it returns these. The message says what was wrong and where ("scan_000003.bin: size
// 1001 bytes is not a multiple of 16").

#include <cassert>
#include <optional>
#include <string>
#include <utility>
#include <variant>

namespace mapkeep {

enum class StatusCode : int {
  kOk = 0,
  kInvalidArgument = 1,  // bad input: malformed file, wrong sizes, NaN where not allowed
  kNotFound = 2,
  kAlreadyExists = 3,
  kCorruption = 4,       // checksum mismatch, truncated record
  kIoError = 5,          // the OS said no (ENOSPC, EIO, ...)
  kUnsupported = 6,      // a valid but unsupported variant (e.g. LAZ)
  kFailedPrecondition = 7,  // e.g. alignment quality gate rejected the session
  kCancelled = 8,
  kResourceExhausted = 9,   // limits: sizes, queue length, disk
  kInternal = 10,
};

const char* StatusCodeName(StatusCode code);

class [[nodiscard]] Status {
 public:
  Status() = default;
  Status(StatusCode code, std::string message) : code_(code), message_(std::move(message)) {}

  static Status Ok() { return {}; }
  static Status InvalidArgument(std::string m) { return {StatusCode::kInvalidArgument, std::move(m)}; }
  static Status NotFound(std::string m) { return {StatusCode::kNotFound, std::move(m)}; }
  static Status AlreadyExists(std::string m) { return {StatusCode::kAlreadyExists, std::move(m)}; }
  static Status Corruption(std::string m) { return {StatusCode::kCorruption, std::move(m)}; }
  static Status IoError(std::string m) { return {StatusCode::kIoError, std::move(m)}; }
  static Status Unsupported(std::string m) { return {StatusCode::kUnsupported, std::move(m)}; }
  static Status FailedPrecondition(std::string m) { return {StatusCode::kFailedPrecondition, std::move(m)}; }
  static Status Cancelled(std::string m) { return {StatusCode::kCancelled, std::move(m)}; }
  static Status ResourceExhausted(std::string m) { return {StatusCode::kResourceExhausted, std::move(m)}; }
  static Status Internal(std::string m) { return {StatusCode::kInternal, std::move(m)}; }

  bool ok() const { return code_ == StatusCode::kOk; }
  StatusCode code() const { return code_; }
  const std::string& message() const { return message_; }
  /// "InvalidArgument: scan.bin: ..." or "OK".
  std::string ToString() const;
  /// Returns a copy whose message is prefixed with `context + ": "`.
  Status WithContext(const std::string& context) const;

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string message_;
};

/// Result<T>: a value or a non-OK Status.
template <typename T>
class [[nodiscard]] Result {
 public:
  Result(T value) : value_(std::move(value)) {}          // NOLINT(runtime/explicit)
  Result(Status status) : status_(std::move(status)) {   // NOLINT(runtime/explicit)
    assert(!status_.ok() && "Result constructed from an OK status without a value");
    if (status_.ok()) status_ = Status::Internal("Result built from OK status without value");
  }

  bool ok() const { return value_.has_value(); }
  const Status& status() const { return status_; }
  T& value() & { assert(ok()); return *value_; }
  const T& value() const& { assert(ok()); return *value_; }
  T&& value() && { assert(ok()); return std::move(*value_); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }

 private:
  std::optional<T> value_;
  Status status_;
};

}  // namespace mapkeep

#define MAPKEEP_CONCAT_INNER(a, b) a##b
#define MAPKEEP_CONCAT(a, b) MAPKEEP_CONCAT_INNER(a, b)

// Propagates a non-OK Status from an expression returning Status. The temporary's name is
// unique per line so that nested uses (a lambda inside the expression) never shadow.
#define MAPKEEP_RETURN_IF_ERROR(expr) \
  MAPKEEP_RETURN_IF_ERROR_IMPL(MAPKEEP_CONCAT(mapkeep_status_, __LINE__), expr)
#define MAPKEEP_RETURN_IF_ERROR_IMPL(tmp, expr) \
  do {                                          \
    ::mapkeep::Status tmp = (expr);             \
    if (!tmp.ok()) return tmp;                  \
  } while (false)
// MAPKEEP_ASSIGN_OR_RETURN(auto cloud, ReadPcd(path));
#define MAPKEEP_ASSIGN_OR_RETURN(lhs, expr) \
  MAPKEEP_ASSIGN_OR_RETURN_IMPL(MAPKEEP_CONCAT(mapkeep_result_, __LINE__), lhs, expr)
#define MAPKEEP_ASSIGN_OR_RETURN_IMPL(tmp, lhs, expr) \
  auto tmp = (expr);                                  \
  if (!tmp.ok()) return tmp.status();                 \
  lhs = std::move(tmp).value()
