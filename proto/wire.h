#pragma once
// The mapkeep wire format (docs/protocol.md): multipart messages
//   [ "MAPKEEP1" ][ type ][ JSON header ][ payload frames... ]
// Decode() takes untrusted frames and never throws: every failure is a WireError with a stable
// code. Encode() produces the frames for a Message. Header field accessors (GetString, GetUint,
// ...) validate types so handlers never touch a JSON value of the wrong type.
//
// Thread safety: free functions, no shared state.

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/common/status.h"

namespace mapkeep::proto {

inline constexpr std::string_view kProtocolId = "MAPKEEP1";
inline constexpr int kProtocolVersion = 1;
inline constexpr size_t kMaxTypeBytes = 32;
inline constexpr size_t kMaxHeaderBytes = 64 * 1024;  // requests and events
/// Replies carry whole documents (a map's version list grows with its history): their header
/// may be larger. Only a client decodes replies, from the server it connected to.
inline constexpr size_t kMaxReplyHeaderBytes = 4u * 1024 * 1024;
inline constexpr size_t kMaxPayloadFrames = 4;
inline constexpr size_t kMaxPayloadBytes = 8u * 1024 * 1024;
inline constexpr size_t kMaxClientIdBytes = 64;

/// Stable error codes of the protocol (docs/protocol.md "Stable error codes").
enum class ErrorCode {
  kBadMessage,
  kUnsupportedVersion,
  kUnknownType,
  kInvalidArgument,
  kNotFound,
  kAlreadyExists,
  kPermissionDenied,
  kResourceExhausted,
  kChecksumMismatch,
  kFailedPrecondition,
  kUnavailable,
  kCancelled,
  kInternal,
};

const char* ErrorCodeName(ErrorCode code);
/// Parses a stable code name; nullopt when unknown.
std::optional<ErrorCode> ErrorCodeFromName(std::string_view name);
/// Maps a Status (core/storage) to the wire code.
ErrorCode ErrorCodeFromStatus(const Status& s);
/// Maps a wire code back to a StatusCode for client-side Status values.
StatusCode StatusCodeFromError(ErrorCode code);

struct WireError {
  ErrorCode code = ErrorCode::kInternal;
  std::string message;
};

/// One decoded message (request, reply or event body).
struct Message {
  std::string type;
  nlohmann::json header = nlohmann::json::object();
  std::vector<std::string> payload;
};

/// Frames as plain byte strings (independent of zmq::message_t so that tests and fuzzers need
/// no sockets).
using Frames = std::vector<std::string>;

/// Decodes untrusted frames. Never throws. On failure returns the WireError; `seq_out` (when
/// given) receives the request's seq if the header was readable enough to have one, else 0.
struct DecodeResult {
  std::optional<Message> message;
  WireError error;
  uint64_t seq = 0;
  bool ok() const { return message.has_value(); }
};
DecodeResult Decode(const Frames& frames, size_t max_header_bytes = kMaxHeaderBytes);

/// Encodes a message. Precondition: type valid and payload within limits (checked; violations
/// are a programming error and return an Internal status).
Result<Frames> Encode(const Message& m, size_t max_header_bytes = kMaxHeaderBytes);

/// Validates a request's common fields (client, seq). Returns an error message or empty.
std::string ValidateRequestHeader(const nlohmann::json& header);

/// Builds replies.
Message OkReply(uint64_t seq, nlohmann::json result, std::vector<std::string> payload = {});
Message ErrorReply(uint64_t seq, ErrorCode code, std::string message);

/// True when `type` is well-formed ([a-z_]{1,32}).
bool IsValidType(std::string_view type);

// ---- typed header accessors; each returns an error message naming the field on failure ----
Result<std::string> GetString(const nlohmann::json& h, const char* key, size_t max_bytes = 4096);
Result<uint64_t> GetUint(const nlohmann::json& h, const char* key);
Result<double> GetNumber(const nlohmann::json& h, const char* key);
Result<bool> GetBool(const nlohmann::json& h, const char* key);
Result<nlohmann::json> GetObject(const nlohmann::json& h, const char* key);
/// Optional variants: nullopt when absent, error when present with the wrong type.
Result<std::optional<std::string>> GetOptString(const nlohmann::json& h, const char* key,
                                                size_t max_bytes = 4096);
Result<std::optional<uint64_t>> GetOptUint(const nlohmann::json& h, const char* key);
/// bbox [x0,y0,x1,y1] of finite numbers with x0<=x1, y0<=y1.
Result<std::optional<std::array<double, 4>>> GetOptBBox(const nlohmann::json& h, const char* key);

/// Map names: [A-Za-z0-9_.-]{1,64}, not starting with '.'.
bool IsValidMapName(std::string_view name);

/// ISO-8601 UTC "2026-12-13T22:10:00Z" of now.
std::string NowIso8601();

}  // namespace mapkeep::proto
