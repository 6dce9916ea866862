#include "daemon/server.h"

#include <fcntl.h>
#include <unistd.h>

#include <chrono>
#include <condition_variable>
#include <deque>
#include <filesystem>
#include <unordered_map>

#include <spdlog/sinks/rotating_file_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "daemon/fs_util.h"
#include "daemon/uploads.h"
#include "proto/checksum.h"
#include "proto/client.h"
#include "proto/keys.h"
#include "proto/session_archive.h"
#include "proto/wire.h"

namespace mapkeep::daemon {
namespace fs = std::filesystem;
using nlohmann::json;
using proto::ErrorCode;

namespace {

constexpr int kPollMs = 200;
constexpr const char* kEventsInproc = "inproc://mapkeepd-events";
constexpr const char* kWakeInproc = "inproc://mapkeepd-wake";
constexpr const char* kZapInproc = "inproc://zeromq.zap.01";
constexpr int64_t kExportTtlUs = int64_t{3600} * 1000000;

std::string PortWildcard(const std::string& ep) {
  if (ep.size() > 2 && ep.compare(ep.size() - 2, 2, ":0") == 0) return ep.substr(0, ep.size() - 1) + "*";
  return ep;
}

struct Peer {
  Role role = Role::kAdmin;
  std::string name;
};

Role RequiredRole(const std::string& type) {
  if (type == "create_map") return Role::kAdmin;
  if (type == "cancel_job" || type == "rollback" || type == "tag") return Role::kOperator;
  return Role::kRobot;
}

const std::set<std::string>& KnownTypes() {
  static const std::set<std::string> k = {
      "hello", "ping", "create_map", "list_maps", "upload_begin", "upload_chunk", "upload_status",
      "upload_commit", "job_status", "list_jobs", "cancel_job", "list_versions", "show_version",
      "history", "diff", "export", "export_chunk", "rollback", "tag", "stats"};
  return k;
}

struct HandlerError {
  ErrorCode code;
  std::string message;
};

struct Handled {
  json result = json::object();
  std::vector<std::string> payload;
  std::optional<HandlerError> error;
};

Handled Fail(ErrorCode c, std::string m) {
  Handled h;
  h.error = HandlerError{c, std::move(m)};
  return h;
}
Handled FailStatus(const Status& s) { return Fail(proto::ErrorCodeFromStatus(s), s.message()); }
Handled Ok(json r, std::vector<std::string> payload = {}) {
  Handled h;
  h.result = std::move(r);
  h.payload = std::move(payload);
  return h;
}

// Requests that change nothing: their replies are not kept for idempotent retries.
bool IsReadOnly(const std::string& t) {
  return t == "hello" || t == "ping" || t == "list_maps" || t == "upload_status" || t == "job_status" ||
         t == "list_jobs" || t == "list_versions" || t == "show_version" || t == "history" || t == "stats" ||
         t == "export_chunk";
}
// The reply cache holds at most this many bytes (besides limits.reply_cache_entries).
constexpr size_t kReplyCacheMaxBytes = 32u << 20;
size_t FramesBytes(const proto::Frames& f) {
  size_t n = 0;
  for (const auto& x : f) n += x.size() + 64;
  return n;
}

// `limit`: keep the newest N entries of a version list (oldest first), and say how many there are.
void KeepNewest(json& doc, const std::optional<uint64_t>& limit) {
  if (!limit || !doc.contains("versions") || !doc["versions"].is_array()) return;
  json& v = doc["versions"];
  doc["total"] = v.size();
  if (v.size() > *limit) v.erase(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() - *limit));
}

#define MK_TRY_ASSIGN(lhs, expr)                        \
  auto MAPKEEP_CONCAT(h_, __LINE__) = (expr);           \
  if (!MAPKEEP_CONCAT(h_, __LINE__).ok())               \
    return FailStatus(MAPKEEP_CONCAT(h_, __LINE__).status()); \
  lhs = std::move(MAPKEEP_CONCAT(h_, __LINE__)).value()

std::string EventTopicJob(int64_t id) { return "job/" + std::to_string(id) + "/"; }
std::string EventTopicMap(const std::string& m) { return "map/" + m + "/"; }

}  // namespace

struct Server::Impl {
  ServerConfig config;
  Backend* backend = nullptr;
  JobRunner runner;
  std::shared_ptr<spdlog::logger> log;
  zmq::context_t ctx{1};
  std::atomic<bool> stop{false};
  std::chrono::steady_clock::time_point started = std::chrono::steady_clock::now();

  // Frontend-owned (created in Start, then used only by the frontend thread).
  std::unique_ptr<zmq::socket_t> router, pub, events_pull, wake_pub;
  std::unique_ptr<zmq::socket_t> zap;  // ZAP thread
  std::optional<UploadManager> uploads;
  std::unordered_map<std::string, proto::Frames> reply_cache;
  std::deque<std::string> reply_order;
  size_t reply_cache_bytes = 0;
  struct ExportFile {
    std::string path;
    uint64_t bytes = 0;
    std::string checksum;
    int64_t last_access_us = 0;
  };
  std::map<std::string, ExportFile> exports;
  uint64_t export_counter = 0;
  uint64_t requests = 0, errors = 0, event_seq = 0;
  std::string events_endpoint_public;

  // Shared between frontend and workers.
  std::mutex cancel_mu;
  std::set<int64_t> cancel_requested;
  std::atomic<int> busy_workers{0};

  std::map<std::string, AllowedClient> allow;  // public key -> client

  std::thread frontend_thread, zap_thread;
  std::vector<std::thread> workers;

  // ---------------- frontend ----------------
  void FrontendLoop();
  void OnRequest(const std::string& identity, const proto::Frames& frames, const Peer& peer);
  Handled Dispatch(const proto::Message& m, const Peer& peer);
  void Publish(const std::string& topic, const std::string& type, json body);
  void PublishJob(const Job& j);
  void WakeWorkers();
  Result<uint64_t> QueuedJobs();

  Handled HandleHello(const Peer& peer);
  Handled HandleCreateMap(const json& h);
  Handled HandleUploadBegin(const json& h, const Peer& peer);
  Handled HandleUploadChunk(const proto::Message& m);
  Handled HandleUploadCommit(const json& h, const Peer& peer);
  Handled HandleJobStatus(const json& h, const Peer& peer);
  Handled HandleListJobs(const json& h, const Peer& peer);
  Handled HandleCancel(const json& h);
  Handled HandleExport(const json& h);
  Handled HandleExportChunk(const json& h);
  Handled HandleDiff(const json& h);
  Handled HandleStats();
  Result<json> MakeExport(const std::function<Result<json>(const std::string&)>& write, const std::string& ext);

  // ---------------- workers & ZAP ----------------
  void WorkerLoop(int index);
  void RunJob(Job job, zmq::socket_t& push);
  void ZapLoop();
};

// =============================== frontend ===============================

void Server::Impl::Publish(const std::string& topic, const std::string& type, json body) {
  body["event_seq"] = ++event_seq;
  body["time"] = proto::NowIso8601();
  auto frames = proto::Encode({type, std::move(body), {}});
  if (!frames.ok()) return;
  proto::Frames f;
  f.push_back(topic);
  f.insert(f.end(), frames->begin(), frames->end());
  (void)proto::SendFrames(*pub, f, /*dontwait=*/true);
}

void Server::Impl::PublishJob(const Job& j) {
  json body = {{"job_id", j.id}, {"map", j.map}, {"state", j.state}, {"stage", j.stage},
               {"progress", j.progress}, {"error", j.error}};
  Publish(EventTopicJob(j.id), "job", body);
  Publish(EventTopicMap(j.map), "job", body);
}

void Server::Impl::WakeWorkers() {
  try {
    wake_pub->send(zmq::str_buffer("w"), zmq::send_flags::dontwait);
  } catch (const zmq::error_t&) {
  }
}

Result<uint64_t> Server::Impl::QueuedJobs() {
  JobQuery q;
  q.state = kJobQueued;
  q.limit = config.limits.max_queued_jobs + 1;
  MAPKEEP_ASSIGN_OR_RETURN(auto jobs, backend->ListJobs(q));
  return static_cast<uint64_t>(jobs.size());
}

void Server::Impl::FrontendLoop() {
  int64_t last_cleanup_us = NowMicros();
  while (!stop.load()) {
    zmq::pollitem_t items[] = {{static_cast<void*>(*router), 0, ZMQ_POLLIN, 0},
                               {static_cast<void*>(*events_pull), 0, ZMQ_POLLIN, 0}};
    try {
      zmq::poll(items, 2, std::chrono::milliseconds(kPollMs));
    } catch (const zmq::error_t& e) {
      if (e.num() == EINTR) continue;
      log->error("frontend poll: {}", e.what());
      break;
    }
    if (items[0].revents & ZMQ_POLLIN) {
      // Up to 64 requests per wake-up so that events are not starved.
      for (int n = 0; n < 64; ++n) {
        proto::Frames frames;
        std::string identity;
        Peer peer;
        bool too_many = false, have = false;
        try {
          zmq::message_t m;
          if (!router->recv(m, zmq::recv_flags::dontwait)) break;
          identity.assign(static_cast<const char*>(m.data()), m.size());
          have = true;
          bool first = true;
          while (m.more()) {
            zmq::message_t part;
            if (!router->recv(part, zmq::recv_flags::none)) break;
            if (first && !allow.empty()) {
              try {
                std::string uid = part.gets("User-Id");
                size_t colon = uid.find(':');
                Role r = Role::kRobot;
                if (colon != std::string::npos && ParseRole(uid.substr(0, colon), &r)) {
                  peer.role = r;
                  peer.name = uid.substr(colon + 1);
                } else {
                  peer.role = Role::kRobot;
                  peer.name = "unknown";
                }
              } catch (const zmq::error_t&) {
                peer.role = Role::kRobot;
                peer.name = "unknown";
              }
            }
            first = false;
            if (frames.size() < 3 + proto::kMaxPayloadFrames) frames.emplace_back(static_cast<const char*>(part.data()), part.size());
            else too_many = true;
            m = std::move(part);
          }
        } catch (const zmq::error_t& e) {
          log->warn("frontend recv: {}", e.what());
          break;
        }
        if (!have) break;
        if (too_many) {
          ++requests;
          ++errors;
          auto f = proto::Encode(proto::ErrorReply(0, ErrorCode::kBadMessage, "too many frames"));
          proto::Frames out{identity};
          out.insert(out.end(), f->begin(), f->end());
          (void)proto::SendFrames(*router, out, true);
          continue;
        }
        OnRequest(identity, frames, peer);
      }
    }
    if (items[1].revents & ZMQ_POLLIN) {
      for (int n = 0; n < 256; ++n) {
        proto::Frames f;
        zmq::message_t m;
        try {
          if (!events_pull->recv(m, zmq::recv_flags::dontwait)) break;
          f.emplace_back(static_cast<const char*>(m.data()), m.size());
          while (m.more()) {
            zmq::message_t part;
            if (!events_pull->recv(part, zmq::recv_flags::none)) break;
            f.emplace_back(static_cast<const char*>(part.data()), part.size());
            m = std::move(part);
          }
        } catch (const zmq::error_t&) {
          break;
        }
        if (f.size() != 3) continue;
        json body = json::parse(f[2], nullptr, false);
        if (body.is_discarded()) continue;
        Publish(f[0], f[1], std::move(body));
      }
    }
    int64_t now = NowMicros();
    if (now - last_cleanup_us > 60 * 1000000) {
      last_cleanup_us = now;
      for (auto it = exports.begin(); it != exports.end();) {
        if (now - it->second.last_access_us > kExportTtlUs) {
          std::error_code ec;
          fs::remove(it->second.path, ec);
          it = exports.erase(it);
        } else {
          ++it;
        }
      }
    }
  }
}

void Server::Impl::OnRequest(const std::string& identity, const proto::Frames& frames, const Peer& peer_in) {
  ++requests;
  proto::DecodeResult d = proto::Decode(frames);
  proto::Message reply;
  std::string cache_key;
  if (!d.ok()) {
    reply = proto::ErrorReply(d.seq, d.error.code, d.error.message);
  } else if (std::string err = proto::ValidateRequestHeader(d.message->header); !err.empty()) {
    reply = proto::ErrorReply(d.seq, ErrorCode::kBadMessage, err);
  } else {
    const auto& h = d.message->header;
    cache_key = h["client"].get<std::string>() + "\n" + std::to_string(d.seq);
    auto cached = reply_cache.find(cache_key);
    if (cached != reply_cache.end()) {
      proto::Frames out{identity};
      out.insert(out.end(), cached->second.begin(), cached->second.end());
      (void)proto::SendFrames(*router, out, true);
      return;
    }
    Peer peer = peer_in;
    if (allow.empty()) {
      // No allow-list: the name the client gives ("NAME/PID-RANDOM" -> NAME), so a version's
      // author is the robot or person, not a process.
      const std::string& id = h["client"].get_ref<const std::string&>();
      peer.name = id.substr(0, id.find('/'));
      if (peer.name.empty()) peer.name = "local";
    }
    Handled r;
    try {
      r = Dispatch(*d.message, peer);
    } catch (const std::exception& e) {  // json type errors etc.: never let a request kill us
      r = Fail(ErrorCode::kInternal, std::string("internal error: ") + e.what());
      log->error("request {} from {}: {}", d.message->type, peer.name, e.what());
    }
    if (r.error) {
      reply = proto::ErrorReply(d.seq, r.error->code, r.error->message);
    } else {
      reply = proto::OkReply(d.seq, std::move(r.result), std::move(r.payload));
    }
    // Reads are answered afresh on a retry: caching them would only hold (possibly large) version
    // lists in memory — the soak test saw RSS grow with the map's history.
    if (IsReadOnly(d.message->type)) cache_key.clear();
  }
  if (reply.type == "error") {
    ++errors;
    log->debug("error reply: {}", reply.header.dump());
  }
  auto enc = proto::Encode(reply, proto::kMaxReplyHeaderBytes);
  if (!enc.ok()) {
    log->error("cannot encode reply: {}", enc.status().ToString());
    enc = proto::Encode(proto::ErrorReply(d.seq, ErrorCode::kResourceExhausted,
                                          "reply too large: " + enc.status().message() +
                                              " (list_versions and history take 'limit': the newest N versions)"));
  }
  if (!cache_key.empty()) {
    reply_cache_bytes += FramesBytes(*enc);
    reply_cache[cache_key] = *enc;
    reply_order.push_back(cache_key);
    while (!reply_order.empty() &&
           (reply_order.size() > config.limits.reply_cache_entries || reply_cache_bytes > kReplyCacheMaxBytes)) {
      auto it = reply_cache.find(reply_order.front());
      if (it != reply_cache.end()) {
        reply_cache_bytes -= FramesBytes(it->second);
        reply_cache.erase(it);
      }
      reply_order.pop_front();
    }
  }
  proto::Frames out{identity};
  out.insert(out.end(), enc->begin(), enc->end());
  (void)proto::SendFrames(*router, out, true);
}

Handled Server::Impl::Dispatch(const proto::Message& m, const Peer& peer) {
  const std::string& t = m.type;
  const json& h = m.header;
  if (!KnownTypes().count(t)) return Fail(ErrorCode::kUnknownType, "unknown message type '" + t + "'");
  if (static_cast<int>(peer.role) < static_cast<int>(RequiredRole(t)))
    return Fail(ErrorCode::kPermissionDenied, std::string("role ") + RoleName(peer.role) + " may not " + t +
                                                   " (needs " + RoleName(RequiredRole(t)) + ")");
  if (stop.load()) return Fail(ErrorCode::kUnavailable, "server is shutting down");
  if (t == "hello") return HandleHello(peer);
  if (t == "ping") return Ok({{"time", proto::NowIso8601()}});
  if (t == "create_map") return HandleCreateMap(h);
  if (t == "list_maps") {
    MK_TRY_ASSIGN(auto r, backend->ListMaps());
    return Ok(r);
  }
  if (t == "upload_begin") return HandleUploadBegin(h, peer);
  if (t == "upload_chunk") return HandleUploadChunk(m);
  if (t == "upload_status") {
    MK_TRY_ASSIGN(auto id, proto::GetString(h, "upload_id", 64));
    MK_TRY_ASSIGN(auto u, uploads->Get(id));
    return Ok(UploadToJson(u, config.limits.chunk_bytes));
  }
  if (t == "upload_commit") return HandleUploadCommit(h, peer);
  if (t == "job_status") return HandleJobStatus(h, peer);
  if (t == "list_jobs") return HandleListJobs(h, peer);
  if (t == "cancel_job") return HandleCancel(h);
  if (t == "list_versions") {
    MK_TRY_ASSIGN(auto map, proto::GetString(h, "map", 128));
    MK_TRY_ASSIGN(auto limit, proto::GetOptUint(h, "limit"));
    MK_TRY_ASSIGN(auto r, backend->ListVersions(map));
    KeepNewest(r, limit);
    return Ok(r);
  }
  if (t == "show_version") {
    MK_TRY_ASSIGN(auto map, proto::GetString(h, "map", 128));
    MK_TRY_ASSIGN(auto v, proto::GetOptUint(h, "version"));
    if (v && *v > UINT32_MAX) return Fail(ErrorCode::kInvalidArgument, "version out of range");
    std::optional<uint32_t> v32;
    if (v) v32 = static_cast<uint32_t>(*v);
    MK_TRY_ASSIGN(auto r, backend->ShowVersion(map, v32));
    return Ok(r);
  }
  if (t == "history") {
    MK_TRY_ASSIGN(auto map, proto::GetString(h, "map", 128));
    MK_TRY_ASSIGN(auto bbox, proto::GetOptBBox(h, "bbox"));
    MK_TRY_ASSIGN(auto limit, proto::GetOptUint(h, "limit"));
    MK_TRY_ASSIGN(auto r, backend->History(map, bbox));
    KeepNewest(r, limit);
    return Ok(r);
  }
  if (t == "diff") return HandleDiff(h);
  if (t == "export") return HandleExport(h);
  if (t == "export_chunk") return HandleExportChunk(h);
  if (t == "rollback") {
    MK_TRY_ASSIGN(auto map, proto::GetString(h, "map", 128));
    MK_TRY_ASSIGN(auto to, proto::GetUint(h, "to_version"));
    MK_TRY_ASSIGN(auto msg, proto::GetString(h, "message"));
    MK_TRY_ASSIGN(auto author, proto::GetOptString(h, "author", 128));
    if (to == 0 || to > UINT32_MAX) return Fail(ErrorCode::kInvalidArgument, "to_version out of range");
    MK_TRY_ASSIGN(auto r, backend->Rollback(map, static_cast<uint32_t>(to), msg, author.value_or(peer.name)));
    Publish(EventTopicMap(map), "version", {{"map", map}, {"version", r.value("version", 0)}, {"job_id", 0}});
    return Ok(r);
  }
  if (t == "tag") {
    MK_TRY_ASSIGN(auto map, proto::GetString(h, "map", 128));
    MK_TRY_ASSIGN(auto v, proto::GetUint(h, "version"));
    MK_TRY_ASSIGN(auto label, proto::GetString(h, "label", 128));
    if (v == 0 || v > UINT32_MAX) return Fail(ErrorCode::kInvalidArgument, "version out of range");
    MK_TRY_ASSIGN(auto r, backend->Tag(map, static_cast<uint32_t>(v), label));
    return Ok(r);
  }
  if (t == "stats") return HandleStats();
  return Fail(ErrorCode::kUnknownType, "unhandled message type '" + t + "'");
}

Handled Server::Impl::HandleHello(const Peer& peer) {
  return Ok({{"server", "mapkeepd"}, {"version", "0.1.0"}, {"protocol", proto::kProtocolVersion},
             {"role", RoleName(peer.role)}, {"name", peer.name}, {"events_endpoint", events_endpoint_public},
             {"chunk_bytes", config.limits.chunk_bytes}, {"max_upload_bytes", config.limits.max_upload_bytes},
             {"curve", !allow.empty()}});
}

Handled Server::Impl::HandleCreateMap(const json& h) {
  MK_TRY_ASSIGN(auto name, proto::GetString(h, "name", 128));
  double tile = 0;
  if (h.contains("tile_size_m")) {
    MK_TRY_ASSIGN(tile, proto::GetNumber(h, "tile_size_m"));
  }
  json meta = json::object();
  if (h.contains("metadata")) {
    MK_TRY_ASSIGN(meta, proto::GetObject(h, "metadata"));
  }
  MK_TRY_ASSIGN(auto r, backend->CreateMap(name, tile, meta));
  log->info("map '{}' created", name);
  return Ok(r);
}

Handled Server::Impl::HandleUploadBegin(const json& h, const Peer& peer) {
  MK_TRY_ASSIGN(auto map, proto::GetString(h, "map", 128));
  MK_TRY_ASSIGN(auto total, proto::GetUint(h, "total_bytes"));
  MK_TRY_ASSIGN(auto checksum, proto::GetString(h, "checksum", 16));
  MK_TRY_ASSIGN(auto format, proto::GetString(h, "format", 64));
  json session = json::object();
  if (h.contains("session")) {
    MK_TRY_ASSIGN(session, proto::GetObject(h, "session"));
  }
  if (format != proto::kArchiveFormat)
    return Fail(ErrorCode::kInvalidArgument, "format '" + format + "' is not " + std::string(proto::kArchiveFormat));
  if (checksum.size() != 16 || checksum.find_first_not_of("0123456789abcdef") != std::string::npos)
    return Fail(ErrorCode::kInvalidArgument, "checksum must be 16 lowercase hex digits (fnv1a64)");
  if (total == 0) return Fail(ErrorCode::kInvalidArgument, "total_bytes is 0");
  MK_TRY_ASSIGN(bool exists, backend->MapExists(map));
  if (!exists) return Fail(ErrorCode::kNotFound, "map '" + map + "' not found");
  // Resume: an upload of the same map, checksum and size already exists.
  auto existing = uploads->Get(UploadManager::UploadId(map, checksum, total));
  if (existing.ok()) return Ok(UploadToJson(*existing, config.limits.chunk_bytes));
  if (total > config.limits.max_upload_bytes)
    return Fail(ErrorCode::kResourceExhausted, "upload of " + std::to_string(total) + " bytes exceeds max_upload_bytes " +
                                                   std::to_string(config.limits.max_upload_bytes));
  MK_TRY_ASSIGN(uint64_t queued, QueuedJobs());
  if (queued >= config.limits.max_queued_jobs)
    return Fail(ErrorCode::kResourceExhausted, "job queue is full (" + std::to_string(queued) + " queued, max_queued_jobs " +
                                                   std::to_string(config.limits.max_queued_jobs) + "); retry later");
  if (uploads->OpenCount() >= config.limits.max_open_uploads)
    return Fail(ErrorCode::kResourceExhausted, "too many open uploads (max_open_uploads " +
                                                   std::to_string(config.limits.max_open_uploads) + ")");
  MK_TRY_ASSIGN(uint64_t free_bytes, FreeDiskBytes(backend->dir()));
  if (free_bytes < total + config.limits.min_free_disk_bytes)
    return Fail(ErrorCode::kResourceExhausted, "not enough free disk: " + std::to_string(free_bytes) + " bytes free, upload needs " +
                                                   std::to_string(total) + " + min_free_disk_bytes " +
                                                   std::to_string(config.limits.min_free_disk_bytes));
  MK_TRY_ASSIGN(auto u, uploads->Begin(map, session, total, checksum, peer.name));
  log->info("upload {} begun: map '{}', {} bytes, by {}", u.id, map, total, peer.name);
  return Ok(UploadToJson(u, config.limits.chunk_bytes));
}

Handled Server::Impl::HandleUploadChunk(const proto::Message& m) {
  const json& h = m.header;
  MK_TRY_ASSIGN(auto id, proto::GetString(h, "upload_id", 64));
  MK_TRY_ASSIGN(auto offset, proto::GetUint(h, "offset"));
  MK_TRY_ASSIGN(auto checksum, proto::GetString(h, "checksum", 16));
  if (m.payload.size() != 1) return Fail(ErrorCode::kBadMessage, "upload_chunk needs exactly one payload frame");
  auto u = uploads->Chunk(id, offset, m.payload[0], checksum);
  if (!u.ok()) return FailStatus(u.status());
  return Ok({{"upload_id", id}, {"received_bytes", u->ReceivedBytes()}, {"complete", u->Complete()}});
}

Handled Server::Impl::HandleUploadCommit(const json& h, const Peer& peer) {
  MK_TRY_ASSIGN(auto id, proto::GetString(h, "upload_id", 64));
  MK_TRY_ASSIGN(auto u, uploads->Get(id));
  if (u.committed) return Ok({{"upload_id", id}, {"job_id", u.job_id}, {"session_id", u.session_id}});
  // A crash between enqueueing and recording the commit: the job exists already.
  JobQuery q;
  q.map = u.map;
  q.limit = 100000;
  MK_TRY_ASSIGN(auto jobs, backend->ListJobs(q));
  for (const auto& j : jobs) {
    if (j.params.value("upload_id", "") == id) {
      auto st = uploads->MarkCommitted(id, j.id, j.session_id);
      if (!st.ok()) return FailStatus(st);
      return Ok({{"upload_id", id}, {"job_id", j.id}, {"session_id", j.session_id}});
    }
  }
  MK_TRY_ASSIGN(uint64_t queued, QueuedJobs());
  if (queued >= config.limits.max_queued_jobs)
    return Fail(ErrorCode::kResourceExhausted, "job queue is full (" + std::to_string(queued) + " queued); retry the commit later");
  MK_TRY_ASSIGN(auto path, uploads->VerifiedDataPath(id));
  {
    MK_TRY_ASSIGN(auto bytes, ReadWholeFile(path));
    auto entries = proto::ParseArchive(bytes);
    if (!entries.ok()) return Fail(ErrorCode::kInvalidArgument, entries.status().message());
  }
  MK_TRY_ASSIGN(auto session_id, backend->PutSession(path, u.owner));
  Job job;
  job.map = u.map;
  job.session_id = session_id;
  job.params = {{"upload_id", id}, {"owner", u.owner}, {"role", RoleName(peer.role)}, {"session", u.session},
                {"pipeline", config.pipeline}};
  MK_TRY_ASSIGN(int64_t job_id, backend->EnqueueJob(job));
  auto st = uploads->MarkCommitted(id, job_id, session_id);
  if (!st.ok()) return FailStatus(st);
  job.id = job_id;
  PublishJob(job);
  WakeWorkers();
  log->info("upload {} committed: session {}, job {} queued for map '{}'", id, session_id, job_id, u.map);
  return Ok({{"upload_id", id}, {"job_id", job_id}, {"session_id", session_id}});
}

Handled Server::Impl::HandleJobStatus(const json& h, const Peer& peer) {
  MK_TRY_ASSIGN(auto id, proto::GetUint(h, "job_id"));
  auto j = backend->GetJob(static_cast<int64_t>(id));
  if (!j.ok()) return FailStatus(j.status());
  if (peer.role == Role::kRobot && j->params.value("owner", "") != peer.name)
    return Fail(ErrorCode::kNotFound, "job " + std::to_string(id) + " not found");
  return Ok(JobToJson(*j));
}

Handled Server::Impl::HandleListJobs(const json& h, const Peer& peer) {
  JobQuery q;
  MK_TRY_ASSIGN(q.map, proto::GetOptString(h, "map", 128));
  MK_TRY_ASSIGN(q.state, proto::GetOptString(h, "state", 32));
  MK_TRY_ASSIGN(auto limit, proto::GetOptUint(h, "limit"));
  q.limit = static_cast<size_t>(std::min<uint64_t>(limit.value_or(100), 10000));
  if (peer.role == Role::kRobot) q.owner = peer.name;
  MK_TRY_ASSIGN(auto jobs, backend->ListJobs(q));
  json arr = json::array();
  for (const auto& j : jobs) arr.push_back(JobToJson(j));
  return Ok({{"jobs", arr}});
}

Handled Server::Impl::HandleCancel(const json& h) {
  MK_TRY_ASSIGN(auto id64, proto::GetUint(h, "job_id"));
  int64_t id = static_cast<int64_t>(id64);
  MK_TRY_ASSIGN(auto j, backend->GetJob(id));
  if (IsTerminalJobState(j.state))
    return Fail(ErrorCode::kFailedPrecondition, "job " + std::to_string(id) + " is already " + j.state);
  {
    std::lock_guard lock(cancel_mu);
    cancel_requested.insert(id);
  }
  if (j.state == kJobQueued) {
    JobPatch p;
    p.state = kJobCancelled;
    p.error = "cancelled by an operator";
    auto st = backend->UpdateJob(id, p);
    if (!st.ok()) return FailStatus(st);
  }
  MK_TRY_ASSIGN(j, backend->GetJob(id));
  PublishJob(j);
  return Ok(JobToJson(j));
}

Result<json> Server::Impl::MakeExport(const std::function<Result<json>(const std::string&)>& write, const std::string& ext) {
  std::string id = "e" + std::to_string(NowMicros()) + "-" + std::to_string(++export_counter);
  std::string dir = backend->dir() + "/tmp/exports";
  std::error_code ec;
  fs::create_directories(dir, ec);
  std::string path = dir + "/" + id + "." + ext;
  MAPKEEP_ASSIGN_OR_RETURN(json doc, write(path));
  MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadWholeFile(path));
  ExportFile f{path, bytes.size(), proto::Fnv1a64Hex(bytes), NowMicros()};
  exports[id] = f;
  json d = {{"export_id", id}, {"total_bytes", f.bytes}, {"checksum", f.checksum}, {"format", ext},
            {"chunk_bytes", config.limits.chunk_bytes}, {"document", doc}};
  return d;
}

Handled Server::Impl::HandleExport(const json& h) {
  MK_TRY_ASSIGN(auto map, proto::GetString(h, "map", 128));
  MK_TRY_ASSIGN(auto v, proto::GetOptUint(h, "version"));
  MK_TRY_ASSIGN(auto bbox, proto::GetOptBBox(h, "bbox"));
  MK_TRY_ASSIGN(auto fmt, proto::GetOptString(h, "format", 8));
  std::string ext = fmt.value_or("ply");
  if (ext != "ply" && ext != "pcd") return Fail(ErrorCode::kInvalidArgument, "format must be ply or pcd");
  if (v && (*v == 0 || *v > UINT32_MAX)) return Fail(ErrorCode::kInvalidArgument, "version out of range");
  std::optional<uint32_t> v32;
  if (v) v32 = static_cast<uint32_t>(*v);
  MK_TRY_ASSIGN(auto d, MakeExport([&](const std::string& p) { return backend->Export(map, v32, bbox, p); }, ext));
  return Ok(d);
}

Handled Server::Impl::HandleExportChunk(const json& h) {
  MK_TRY_ASSIGN(auto id, proto::GetString(h, "export_id", 64));
  MK_TRY_ASSIGN(auto offset, proto::GetUint(h, "offset"));
  MK_TRY_ASSIGN(auto length, proto::GetUint(h, "length"));
  auto it = exports.find(id);
  if (it == exports.end()) return Fail(ErrorCode::kNotFound, "export '" + id + "' not found (expired or server restarted)");
  ExportFile& f = it->second;
  f.last_access_us = NowMicros();
  if (offset > f.bytes) return Fail(ErrorCode::kInvalidArgument, "offset beyond the export's " + std::to_string(f.bytes) + " bytes");
  length = std::min<uint64_t>({length, f.bytes - offset, config.limits.chunk_bytes});
  std::string buf(length, '\0');
  int fd = ::open(f.path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return Fail(ErrorCode::kInternal, "export file vanished");
  ssize_t n = ::pread(fd, buf.data(), length, static_cast<off_t>(offset));
  ::close(fd);
  if (n != static_cast<ssize_t>(length)) return Fail(ErrorCode::kInternal, "export read failed");
  return Ok({{"export_id", id}, {"offset", offset}, {"length", length}}, {std::move(buf)});
}

Handled Server::Impl::HandleDiff(const json& h) {
  MK_TRY_ASSIGN(auto map, proto::GetString(h, "map", 128));
  MK_TRY_ASSIGN(auto a, proto::GetUint(h, "a"));
  MK_TRY_ASSIGN(auto b, proto::GetUint(h, "b"));
  if (a > UINT32_MAX || b > UINT32_MAX) return Fail(ErrorCode::kInvalidArgument, "version out of range");
  bool points = false;
  if (h.contains("points")) {
    MK_TRY_ASSIGN(points, proto::GetBool(h, "points"));
  }
  if (!points) {
    MK_TRY_ASSIGN(auto r, backend->Diff(map, static_cast<uint32_t>(a), static_cast<uint32_t>(b), "", ""));
    return Ok(r);
  }
  std::string removed_path;
  json doc;
  MK_TRY_ASSIGN(auto added, MakeExport(
                                [&](const std::string& added_path) -> Result<json> {
                                  removed_path = added_path.substr(0, added_path.size() - 4) + "-removed.ply";
                                  MAPKEEP_ASSIGN_OR_RETURN(doc, backend->Diff(map, static_cast<uint32_t>(a),
                                                                              static_cast<uint32_t>(b), added_path, removed_path));
                                  return doc;
                                },
                                "ply"));
  MK_TRY_ASSIGN(auto removed, MakeExport([&](const std::string& p) -> Result<json> {
    std::error_code ec;
    fs::rename(removed_path, p, ec);
    if (ec) return Status::Internal("diff: " + ec.message());
    return json::object();
  }, "ply"));
  added.erase("document");
  removed.erase("document");
  doc["added_export"] = added;
  doc["removed_export"] = removed;
  return Ok(doc);
}

Handled Server::Impl::HandleStats() {
  JobQuery q;
  q.limit = 1000000;
  MK_TRY_ASSIGN(auto jobs, backend->ListJobs(q));
  json counts = {{kJobQueued, 0}, {kJobRunning, 0}, {kJobSucceeded, 0}, {kJobFailed, 0}, {kJobCancelled, 0}};
  uint64_t redos = 0;  // commits redone on a moved head (region conflicts), over the listed jobs
  for (const auto& j : jobs) {
    counts[j.state] = counts.value(j.state, 0) + 1;
    if (j.result.contains("redone_on_new_head") && j.result["redone_on_new_head"].is_number_unsigned())
      redos += j.result["redone_on_new_head"].get<uint64_t>();
  }
  auto store = backend->Stats();
  auto free_bytes = FreeDiskBytes(backend->dir());
  double uptime = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return Ok({{"uptime_s", uptime}, {"requests", requests}, {"errors", errors}, {"jobs", counts},
             {"queue_depth", counts[kJobQueued]}, {"commit_redos", redos}, {"workers", config.workers},
             {"busy_workers", busy_workers.load()},
             {"uploads_open", uploads->OpenCount()}, {"store", store.ok() ? *store : json::object()},
             {"free_disk_bytes", free_bytes.ok() ? *free_bytes : 0}, {"curve", !allow.empty()}});
}

// =============================== workers ===============================

void Server::Impl::WorkerLoop(int index) {
  zmq::socket_t push(ctx, zmq::socket_type::push);
  push.set(zmq::sockopt::linger, 0);
  push.connect(kEventsInproc);
  zmq::socket_t wake(ctx, zmq::socket_type::sub);
  wake.set(zmq::sockopt::linger, 0);
  wake.set(zmq::sockopt::subscribe, "");
  wake.connect(kWakeInproc);
  log->debug("worker {} started", index);
  while (!stop.load()) {
    auto claimed = backend->ClaimNextJob();
    if (claimed.ok() && claimed->has_value()) {
      busy_workers++;
      RunJob(std::move(**claimed), push);
      busy_workers--;
      continue;
    }
    if (!claimed.ok()) log->error("worker {}: claiming a job failed: {}", index, claimed.status().ToString());
    zmq::pollitem_t item{static_cast<void*>(wake), 0, ZMQ_POLLIN, 0};
    try {
      zmq::poll(&item, 1, std::chrono::milliseconds(500));
      zmq::message_t m;
      while (wake.recv(m, zmq::recv_flags::dontwait)) {
      }
    } catch (const zmq::error_t&) {
    }
  }
}

void Server::Impl::RunJob(Job job, zmq::socket_t& push) {
  auto send_event = [&](const std::string& topic, const std::string& type, const json& body) {
    proto::Frames f{topic, type, body.dump(-1, ' ', false, json::error_handler_t::replace)};
    (void)proto::SendFrames(push, f, true);
  };
  auto job_event = [&](const Job& j) {
    json body = {{"job_id", j.id}, {"map", j.map}, {"state", j.state}, {"stage", j.stage},
                 {"progress", j.progress}, {"error", j.error}};
    send_event(EventTopicJob(j.id), "job", body);
    send_event(EventTopicMap(j.map), "job", body);
  };
  log->info("job {} (map '{}', attempt {}) started", job.id, job.map, job.attempts);
  job_event(job);
  JobContext ctx;
  ctx.job = job;
  ctx.backend = backend;
  ctx.work_dir = backend->dir() + "/tmp/job-" + std::to_string(job.id) + "-" + std::to_string(job.attempts);
  std::error_code ec;
  fs::remove_all(ctx.work_dir, ec);
  fs::create_directories(ctx.work_dir, ec);
  ctx.progress = [&](const std::string& stage, double fraction) {
    JobPatch p;
    p.stage = stage;
    p.progress = fraction;
    (void)backend->UpdateJob(job.id, p);
    job.stage = stage;
    job.progress = fraction;
    job_event(job);
  };
  // Several nodes (backend "postgres"): the job is this node's only while its lease is renewed.
  // A heartbeat thread renews it every lease_s / 3; when the renewal is refused (the lease ran
  // out, e.g. the node stalled, and another node took the job over) the job stops here and its
  // end is not recorded by this node.
  std::atomic<bool> lease_lost{false};
  std::mutex hb_mu;
  std::condition_variable hb_cv;
  bool hb_done = false;
  std::thread heartbeat;
  if (config.backend == "postgres") {
    const auto period = std::chrono::milliseconds(static_cast<int64_t>(config.postgres.lease_s * 1000.0 / 3.0));
    heartbeat = std::thread([&, period] {
      std::unique_lock lock(hb_mu);
      while (!hb_cv.wait_for(lock, period, [&] { return hb_done; })) {
        lock.unlock();
        Status r = backend->RenewJobLease(job.id);
        if (!r.ok()) {
          if (r.code() == StatusCode::kFailedPrecondition) lease_lost = true;
          log->warn("job {}: lease renewal failed: {}", job.id, r.ToString());
        }
        lock.lock();
        if (lease_lost.load()) return;
      }
    });
  }
  ctx.cancelled = [&] {
    if (stop.load() || lease_lost.load()) return true;
    std::lock_guard lock(cancel_mu);
    return cancel_requested.count(job.id) > 0;
  };
  Status st;
  auto path = backend->SessionPath(job.session_id);
  if (!path.ok()) {
    st = path.status();
  } else {
    ctx.session_archive = *path;
    try {
      st = runner(ctx);
    } catch (const std::exception& e) {
      st = Status::Internal(std::string("job runner threw: ") + e.what());
    }
  }
  fs::remove_all(ctx.work_dir, ec);
  if (heartbeat.joinable()) {
    {
      std::lock_guard lock(hb_mu);
      hb_done = true;
    }
    hb_cv.notify_all();
    heartbeat.join();
  }
  if (lease_lost.load()) {
    log->warn("job {} (map '{}') lost its lease: another node runs it now; its end is not recorded here", job.id, job.map);
    std::lock_guard lock(cancel_mu);
    cancel_requested.erase(job.id);
    return;
  }
  JobPatch p;
  if (st.ok()) {
    p.state = kJobSucceeded;
    p.progress = 1.0;
    p.result = ctx.result;
    p.version = ctx.version;
    p.error = "";
  } else if (st.code() == StatusCode::kCancelled && stop.load()) {
    p.state = kJobQueued;  // shutting down: finishes after the restart
    log->info("job {} re-queued (shutdown)", job.id);
  } else if (st.code() == StatusCode::kCancelled) {
    p.state = kJobCancelled;
    p.error = st.message();
  } else {
    p.state = kJobFailed;
    p.error = st.ToString();
  }
  auto ust = backend->UpdateJob(job.id, p);
  if (!ust.ok()) log->error("job {}: recording its end failed: {}", job.id, ust.ToString());
  {
    std::lock_guard lock(cancel_mu);
    cancel_requested.erase(job.id);
  }
  auto final_job = backend->GetJob(job.id);
  if (final_job.ok()) job = *final_job;
  job_event(job);
  if (st.ok() && ctx.version > 0) {
    json v = {{"job_id", job.id}, {"map", job.map}, {"version", ctx.version}};
    send_event(EventTopicMap(job.map), "version", v);
    send_event(EventTopicJob(job.id), "version", v);
  }
  if (st.ok()) log->info("job {} succeeded: map '{}' version {}", job.id, job.map, ctx.version);
  else log->warn("job {} ended {}: {}", job.id, job.state, st.ToString());
}

// =============================== ZAP ===============================

void Server::Impl::ZapLoop() {
  while (!stop.load()) {
    zmq::pollitem_t item{static_cast<void*>(*zap), 0, ZMQ_POLLIN, 0};
    try {
      zmq::poll(&item, 1, std::chrono::milliseconds(kPollMs));
    } catch (const zmq::error_t& e) {
      if (e.num() == EINTR) continue;
      break;
    }
    if (!(item.revents & ZMQ_POLLIN)) continue;
    proto::Frames f;
    bool too_many = false;
    if (!proto::RecvFrames(*zap, &f, 16, &too_many)) continue;
    // ZAP 1.0: version, request id, domain, address, identity, mechanism, credentials...
    std::string request_id = f.size() > 1 ? f[1] : "";
    std::string status = "400", text = "denied", user;
    if (f.size() >= 7 && f[0] == "1.0" && f[5] == "CURVE" && f[6].size() == 32) {
      char z85[41] = {0};
      zmq_z85_encode(z85, reinterpret_cast<const uint8_t*>(f[6].data()), 32);
      auto it = allow.find(z85);
      if (it != allow.end()) {
        status = "200";
        text = "OK";
        user = std::string(RoleName(it->second.role)) + ":" + it->second.name;
      } else {
        log->warn("ZAP: refused unknown CURVE key {} from {}", z85, f[3]);
      }
    } else if (f.size() >= 6) {
      log->warn("ZAP: refused mechanism {} from {}", f[5], f[3]);
    }
    proto::Frames reply{"1.0", request_id, status, text, user, ""};
    (void)proto::SendFrames(*zap, reply);
  }
}

// =============================== lifecycle ===============================

Result<std::unique_ptr<Server>> Server::Start(const ServerConfig& config, Backend* backend, JobRunner runner,
                                              std::shared_ptr<spdlog::logger> log) {
  std::unique_ptr<Server> s(new Server());
  s->impl_ = std::make_unique<Impl>();
  Impl& im = *s->impl_;
  im.config = config;
  im.backend = backend;
  im.runner = std::move(runner);
  im.log = log ? log : spdlog::default_logger();
  MAPKEEP_ASSIGN_OR_RETURN(auto up, UploadManager::Open(backend->dir(), config.limits.upload_sync_bytes));
  im.uploads.emplace(std::move(up));
  {
    std::error_code ec;
    fs::remove_all(backend->dir() + "/tmp/exports", ec);
  }
  MAPKEEP_ASSIGN_OR_RETURN(int requeued, backend->RequeueRunningJobs());
  if (requeued > 0) im.log->info("re-queued {} job(s) left running by the previous run", requeued);

  std::string frontend = config.frontend_endpoint, events = config.events_endpoint;
  proto::KeyPair server_keys;
  const bool curve = !config.server_key_file.empty();
  if (curve) {
    MAPKEEP_ASSIGN_OR_RETURN(server_keys, proto::ReadKeyFile(config.server_key_file));
    if (server_keys.secret_key.empty())
      return Status::InvalidArgument(config.server_key_file + ": the server key file needs the secret key");
    if (config.clients.empty())
      return Status::InvalidArgument("CURVE is configured but auth.clients is empty: no client could connect");
    for (const auto& c : config.clients) im.allow[c.public_key] = c;
  } else {
    bool c1 = false, c2 = false;
    frontend = ForceLoopback(frontend, &c1);
    events = ForceLoopback(events, &c2);
    if (c1 || c2)
      im.log->warn("no CURVE keys configured: binding loopback only ({} and {}); configure auth to serve other hosts",
                   frontend, events);
    else
      im.log->info("no CURVE keys configured: loopback only, every local client is admin");
  }
  try {
    if (curve) {
      im.zap = std::make_unique<zmq::socket_t>(im.ctx, zmq::socket_type::rep);
      im.zap->set(zmq::sockopt::linger, 0);
      im.zap->bind(kZapInproc);
    }
    auto setup_server_socket = [&](zmq::socket_t& sock) {
      sock.set(zmq::sockopt::linger, 0);
      if (curve) {
        sock.set(zmq::sockopt::curve_server, 1);
        sock.set(zmq::sockopt::curve_secretkey, server_keys.secret_key);
        sock.set(zmq::sockopt::zap_domain, "mapkeep");
      }
    };
    im.router = std::make_unique<zmq::socket_t>(im.ctx, zmq::socket_type::router);
    setup_server_socket(*im.router);
    im.router->set(zmq::sockopt::maxmsgsize, static_cast<int64_t>(proto::kMaxPayloadBytes + proto::kMaxHeaderBytes));
    im.router->set(zmq::sockopt::rcvhwm, 256);
    im.router->set(zmq::sockopt::sndhwm, 1024);
    im.router->bind(PortWildcard(frontend));
    s->frontend_endpoint_ = im.router->get(zmq::sockopt::last_endpoint);
    im.pub = std::make_unique<zmq::socket_t>(im.ctx, zmq::socket_type::pub);
    setup_server_socket(*im.pub);
    im.pub->set(zmq::sockopt::sndhwm, 10000);
    im.pub->bind(PortWildcard(events));
    s->events_endpoint_ = im.pub->get(zmq::sockopt::last_endpoint);
    im.events_pull = std::make_unique<zmq::socket_t>(im.ctx, zmq::socket_type::pull);
    im.events_pull->set(zmq::sockopt::linger, 0);
    im.events_pull->bind(kEventsInproc);
    im.wake_pub = std::make_unique<zmq::socket_t>(im.ctx, zmq::socket_type::pub);
    im.wake_pub->set(zmq::sockopt::linger, 0);
    im.wake_pub->bind(kWakeInproc);
  } catch (const zmq::error_t& e) {
    return Status::InvalidArgument(std::string("cannot bind ") + frontend + " / " + events + ": " + e.what());
  }
  im.events_endpoint_public = s->events_endpoint_;
  if (curve) s->public_key_ = server_keys.public_key;
  // Threads start here; from now on each socket is used only by its thread.
  if (curve) im.zap_thread = std::thread([&im] { im.ZapLoop(); });
  im.frontend_thread = std::thread([&im] { im.FrontendLoop(); });
  for (int i = 0; i < config.workers; ++i) im.workers.emplace_back([&im, i] { im.WorkerLoop(i); });
  im.log->info("mapkeepd serving {} (events {}), {} worker(s), store {}{}", s->frontend_endpoint_, s->events_endpoint_,
               config.workers, backend->dir(), curve ? ", CURVE on" : "");
  return s;
}

void Server::Stop() {
  if (!impl_) return;
  Impl& im = *impl_;
  im.stop.store(true);
  for (auto& w : im.workers)
    if (w.joinable()) w.join();
  if (im.frontend_thread.joinable()) im.frontend_thread.join();
  if (im.zap_thread.joinable()) im.zap_thread.join();
  // Close sockets before the context (in this thread, after their threads ended).
  im.router.reset();
  im.pub.reset();
  im.events_pull.reset();
  im.wake_pub.reset();
  im.zap.reset();
}

Server::~Server() {
  Stop();
  if (impl_) impl_->log->info("mapkeepd stopped");
}

std::shared_ptr<spdlog::logger> MakeLogger(const ServerConfig& config) {
  std::vector<spdlog::sink_ptr> sinks;
  sinks.push_back(std::make_shared<spdlog::sinks::stderr_color_sink_mt>());
  if (!config.log_file.empty()) {
    try {
      sinks.push_back(std::make_shared<spdlog::sinks::rotating_file_sink_mt>(
          config.log_file, static_cast<size_t>(config.log_max_bytes), static_cast<size_t>(config.log_max_files)));
    } catch (const spdlog::spdlog_ex& e) {
      // Fall back to console only; main reports it.
      (void)e;
    }
  }
  auto log = std::make_shared<spdlog::logger>("mapkeepd", sinks.begin(), sinks.end());
  log->set_level(spdlog::level::from_str(config.log_level));
  log->set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ [%t] %v");
  log->flush_on(spdlog::level::info);
  return log;
}

}  // namespace mapkeep::daemon
