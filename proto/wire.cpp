#include "proto/wire.h"

#include <cmath>
#include <ctime>

namespace mapkeep::proto {
namespace {

struct CodeName {
  ErrorCode code;
  const char* name;
};
constexpr CodeName kCodeNames[] = {
    {ErrorCode::kBadMessage, "BAD_MESSAGE"},
    {ErrorCode::kUnsupportedVersion, "UNSUPPORTED_VERSION"},
    {ErrorCode::kUnknownType, "UNKNOWN_TYPE"},
    {ErrorCode::kInvalidArgument, "INVALID_ARGUMENT"},
    {ErrorCode::kNotFound, "NOT_FOUND"},
    {ErrorCode::kAlreadyExists, "ALREADY_EXISTS"},
    {ErrorCode::kPermissionDenied, "PERMISSION_DENIED"},
    {ErrorCode::kResourceExhausted, "RESOURCE_EXHAUSTED"},
    {ErrorCode::kChecksumMismatch, "CHECKSUM_MISMATCH"},
    {ErrorCode::kFailedPrecondition, "FAILED_PRECONDITION"},
    {ErrorCode::kUnavailable, "UNAVAILABLE"},
    {ErrorCode::kCancelled, "CANCELLED"},
    {ErrorCode::kInternal, "INTERNAL"},
};

}  // namespace

const char* ErrorCodeName(ErrorCode code) {
  for (const auto& cn : kCodeNames)
    if (cn.code == code) return cn.name;
  return "INTERNAL";
}

std::optional<ErrorCode> ErrorCodeFromName(std::string_view name) {
  for (const auto& cn : kCodeNames)
    if (name == cn.name) return cn.code;
  return std::nullopt;
}

ErrorCode ErrorCodeFromStatus(const Status& s) {
  switch (s.code()) {
    case StatusCode::kOk: return ErrorCode::kInternal;
    case StatusCode::kInvalidArgument: return ErrorCode::kInvalidArgument;
    case StatusCode::kNotFound: return ErrorCode::kNotFound;
    case StatusCode::kAlreadyExists: return ErrorCode::kAlreadyExists;
    case StatusCode::kCorruption: return ErrorCode::kChecksumMismatch;
    case StatusCode::kIoError: return ErrorCode::kInternal;
    case StatusCode::kUnsupported: return ErrorCode::kUnavailable;
    case StatusCode::kFailedPrecondition: return ErrorCode::kFailedPrecondition;
    case StatusCode::kCancelled: return ErrorCode::kCancelled;
    case StatusCode::kResourceExhausted: return ErrorCode::kResourceExhausted;
    case StatusCode::kInternal: return ErrorCode::kInternal;
  }
  return ErrorCode::kInternal;
}

StatusCode StatusCodeFromError(ErrorCode code) {
  switch (code) {
    case ErrorCode::kBadMessage:
    case ErrorCode::kUnsupportedVersion:
    case ErrorCode::kUnknownType:
    case ErrorCode::kInvalidArgument: return StatusCode::kInvalidArgument;
    case ErrorCode::kNotFound: return StatusCode::kNotFound;
    case ErrorCode::kAlreadyExists: return StatusCode::kAlreadyExists;
    case ErrorCode::kPermissionDenied: return StatusCode::kFailedPrecondition;
    case ErrorCode::kResourceExhausted: return StatusCode::kResourceExhausted;
    case ErrorCode::kChecksumMismatch: return StatusCode::kCorruption;
    case ErrorCode::kFailedPrecondition: return StatusCode::kFailedPrecondition;
    case ErrorCode::kUnavailable: return StatusCode::kUnsupported;
    case ErrorCode::kCancelled: return StatusCode::kCancelled;
    case ErrorCode::kInternal: return StatusCode::kInternal;
  }
  return StatusCode::kInternal;
}

bool IsValidType(std::string_view type) {
  if (type.empty() || type.size() > kMaxTypeBytes) return false;
  for (char c : type)
    if (!((c >= 'a' && c <= 'z') || c == '_')) return false;
  return true;
}

bool IsValidMapName(std::string_view name) {
  if (name.empty() || name.size() > 64 || name[0] == '.') return false;
  for (char c : name) {
    bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
              c == '_' || c == '-' || c == '.';
    if (!ok) return false;
  }
  return true;
}

DecodeResult Decode(const Frames& frames, size_t max_header_bytes) {
  DecodeResult r;
  auto fail = [&r](ErrorCode c, std::string m) {
    r.error = {c, std::move(m)};
    return r;
  };
  if (frames.size() < 3) return fail(ErrorCode::kBadMessage, "message has " + std::to_string(frames.size()) + " frames, needs at least 3");
  if (frames.size() > 3 + kMaxPayloadFrames)
    return fail(ErrorCode::kBadMessage, "message has " + std::to_string(frames.size()) +
                                            " frames, at most " + std::to_string(3 + kMaxPayloadFrames) + " allowed");
  if (frames[0] != kProtocolId) {
    if (frames[0].size() == kProtocolId.size() && frames[0].compare(0, 7, "MAPKEEP") == 0)
      return fail(ErrorCode::kUnsupportedVersion, "protocol version frame is not MAPKEEP1");
    return fail(ErrorCode::kUnsupportedVersion, "first frame is not the protocol id MAPKEEP1");
  }
  const std::string& type = frames[1];
  if (!IsValidType(type)) return fail(ErrorCode::kBadMessage, "message type frame is not [a-z_]{1,32}");
  const std::string& hdr = frames[2];
  if (hdr.size() > max_header_bytes)
    return fail(ErrorCode::kBadMessage, "header is " + std::to_string(hdr.size()) + " bytes, limit " +
                                            std::to_string(max_header_bytes));
  nlohmann::json j = nlohmann::json::parse(hdr.begin(), hdr.end(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return fail(ErrorCode::kBadMessage, "header is not valid JSON");
  if (!j.is_object()) return fail(ErrorCode::kBadMessage, "header is not a JSON object");
  auto it = j.find("seq");
  if (it != j.end() && it->is_number_unsigned()) r.seq = it->get<uint64_t>();
  Message m;
  m.type = type;
  m.header = std::move(j);
  for (size_t i = 3; i < frames.size(); ++i) {
    if (frames[i].size() > kMaxPayloadBytes)
      return fail(ErrorCode::kBadMessage, "payload frame " + std::to_string(i) + " is " +
                                              std::to_string(frames[i].size()) + " bytes, limit " +
                                              std::to_string(kMaxPayloadBytes));
    m.payload.push_back(frames[i]);
  }
  r.message = std::move(m);
  return r;
}

Result<Frames> Encode(const Message& m, size_t max_header_bytes) {
  if (!IsValidType(m.type)) return Status::Internal("invalid message type '" + m.type + "'");
  if (m.payload.size() > kMaxPayloadFrames) return Status::Internal("too many payload frames");
  Frames f;
  f.reserve(3 + m.payload.size());
  f.emplace_back(kProtocolId);
  f.push_back(m.type);
  // dump with replace: invalid UTF-8 in strings never throws.
  f.push_back(m.header.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace));
  if (f.back().size() > max_header_bytes)
    return Status::ResourceExhausted("header of " + std::to_string(f.back().size()) + " bytes exceeds the limit of " +
                                     std::to_string(max_header_bytes));
  for (const auto& p : m.payload) {
    if (p.size() > kMaxPayloadBytes) return Status::Internal("payload frame exceeds 8 MiB");
    f.push_back(p);
  }
  return f;
}

std::string ValidateRequestHeader(const nlohmann::json& header) {
  auto c = header.find("client");
  if (c == header.end() || !c->is_string()) return "header field 'client' missing or not a string";
  const auto& cs = c->get_ref<const std::string&>();
  if (cs.empty() || cs.size() > kMaxClientIdBytes) return "header field 'client' must be 1..64 bytes";
  auto s = header.find("seq");
  if (s == header.end() || !s->is_number_unsigned()) return "header field 'seq' missing or not an unsigned integer";
  return {};
}

Message OkReply(uint64_t seq, nlohmann::json result, std::vector<std::string> payload) {
  Message m;
  m.type = "ok";
  m.header = {{"seq", seq}, {"result", std::move(result)}};
  m.payload = std::move(payload);
  return m;
}

Message ErrorReply(uint64_t seq, ErrorCode code, std::string message) {
  Message m;
  m.type = "error";
  m.header = {{"seq", seq}, {"error", {{"code", ErrorCodeName(code)}, {"message", std::move(message)}}}};
  return m;
}

Result<std::string> GetString(const nlohmann::json& h, const char* key, size_t max_bytes) {
  auto it = h.find(key);
  if (it == h.end()) return Status::InvalidArgument(std::string("field '") + key + "' missing");
  if (!it->is_string()) return Status::InvalidArgument(std::string("field '") + key + "' is not a string");
  const auto& s = it->get_ref<const std::string&>();
  if (s.size() > max_bytes) return Status::InvalidArgument(std::string("field '") + key + "' is too long");
  return s;
}

Result<uint64_t> GetUint(const nlohmann::json& h, const char* key) {
  auto it = h.find(key);
  if (it == h.end()) return Status::InvalidArgument(std::string("field '") + key + "' missing");
  if (!it->is_number_unsigned())
    return Status::InvalidArgument(std::string("field '") + key + "' is not an unsigned integer");
  return it->get<uint64_t>();
}

Result<double> GetNumber(const nlohmann::json& h, const char* key) {
  auto it = h.find(key);
  if (it == h.end()) return Status::InvalidArgument(std::string("field '") + key + "' missing");
  if (!it->is_number()) return Status::InvalidArgument(std::string("field '") + key + "' is not a number");
  double v = it->get<double>();
  if (!std::isfinite(v)) return Status::InvalidArgument(std::string("field '") + key + "' is not finite");
  return v;
}

Result<bool> GetBool(const nlohmann::json& h, const char* key) {
  auto it = h.find(key);
  if (it == h.end()) return Status::InvalidArgument(std::string("field '") + key + "' missing");
  if (!it->is_boolean()) return Status::InvalidArgument(std::string("field '") + key + "' is not a boolean");
  return it->get<bool>();
}

Result<nlohmann::json> GetObject(const nlohmann::json& h, const char* key) {
  auto it = h.find(key);
  if (it == h.end()) return Status::InvalidArgument(std::string("field '") + key + "' missing");
  if (!it->is_object()) return Status::InvalidArgument(std::string("field '") + key + "' is not an object");
  return *it;
}

Result<std::optional<std::string>> GetOptString(const nlohmann::json& h, const char* key, size_t max_bytes) {
  if (!h.contains(key) || h.at(key).is_null()) return std::optional<std::string>();
  MAPKEEP_ASSIGN_OR_RETURN(auto s, GetString(h, key, max_bytes));
  return std::optional<std::string>(std::move(s));
}

Result<std::optional<uint64_t>> GetOptUint(const nlohmann::json& h, const char* key) {
  if (!h.contains(key) || h.at(key).is_null()) return std::optional<uint64_t>();
  MAPKEEP_ASSIGN_OR_RETURN(auto v, GetUint(h, key));
  return std::optional<uint64_t>(v);
}

Result<std::optional<std::array<double, 4>>> GetOptBBox(const nlohmann::json& h, const char* key) {
  using R = std::optional<std::array<double, 4>>;
  if (!h.contains(key) || h.at(key).is_null()) return R();
  const auto& b = h.at(key);
  if (!b.is_array() || b.size() != 4)
    return Status::InvalidArgument(std::string("field '") + key + "' is not [x0,y0,x1,y1]");
  std::array<double, 4> v{};
  for (size_t i = 0; i < 4; ++i) {
    if (!b[i].is_number()) return Status::InvalidArgument(std::string("field '") + key + "' has a non-number");
    v[i] = b[i].get<double>();
    if (!std::isfinite(v[i])) return Status::InvalidArgument(std::string("field '") + key + "' has a non-finite number");
  }
  if (v[0] > v[2] || v[1] > v[3]) return Status::InvalidArgument(std::string("field '") + key + "' has x0>x1 or y0>y1");
  return R(v);
}

std::string NowIso8601() {
  std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

}  // namespace mapkeep::proto
