#include "proto/client.h"

#include <unistd.h>

#include <chrono>
#include <random>

namespace mapkeep::proto {

Status SendFrames(zmq::socket_t& s, const Frames& frames, bool dontwait) {
  try {
    for (size_t i = 0; i < frames.size(); ++i) {
      zmq::send_flags f = (i + 1 < frames.size()) ? zmq::send_flags::sndmore : zmq::send_flags::none;
      if (dontwait) f = f | zmq::send_flags::dontwait;
      auto r = s.send(zmq::buffer(frames[i]), f);
      if (!r) return Status::ResourceExhausted("send would block");
    }
  } catch (const zmq::error_t& e) {
    return Status::IoError(std::string("zmq send: ") + e.what());
  }
  return Status::Ok();
}

bool RecvFrames(zmq::socket_t& s, Frames* out, size_t max_frames, bool* too_many) {
  out->clear();
  if (too_many) *too_many = false;
  try {
    while (true) {
      zmq::message_t m;
      auto r = s.recv(m, zmq::recv_flags::none);
      if (!r) return false;
      if (out->size() < max_frames) {
        out->emplace_back(static_cast<const char*>(m.data()), m.size());
      } else if (too_many) {
        *too_many = true;
      }
      if (!m.more()) break;
    }
  } catch (const zmq::error_t&) {
    return false;
  }
  return true;
}

Status ApplyClientCurve(zmq::socket_t& s, const ClientOptions& o) {
  if (!o.client_keys) return Status::Ok();
  if (o.server_public_key.empty()) return Status::InvalidArgument("a client key needs the server's public key (--server-key)");
  try {
    s.set(zmq::sockopt::curve_serverkey, o.server_public_key);
    s.set(zmq::sockopt::curve_publickey, o.client_keys->public_key);
    s.set(zmq::sockopt::curve_secretkey, o.client_keys->secret_key);
  } catch (const zmq::error_t& e) {
    return Status::InvalidArgument(std::string("CURVE keys rejected by libzmq: ") + e.what());
  }
  return Status::Ok();
}

Client::Client(ClientOptions options, zmq::context_t* ctx, std::unique_ptr<zmq::context_t> own)
    : options_(std::move(options)), own_ctx_(std::move(own)), ctx_(ctx ? ctx : own_ctx_.get()) {}

Client::~Client() { socket_.reset(); }

Result<std::unique_ptr<Client>> Client::Connect(ClientOptions options, zmq::context_t* ctx) {
  if (options.endpoint.empty()) return Status::InvalidArgument("no server endpoint (--server tcp://HOST:PORT)");
  if (options.client_id.empty()) {
    char host[64] = {0};
    gethostname(host, sizeof host - 1);
    std::random_device rd;
    options.client_id = std::string(host).substr(0, 40) + "/" + std::to_string(getpid()) + "-" +
                        std::to_string(rd() % 100000);
  }
  if (options.client_id.size() > kMaxClientIdBytes) options.client_id.resize(kMaxClientIdBytes);
  std::unique_ptr<zmq::context_t> own;
  if (!ctx) own = std::make_unique<zmq::context_t>(1);
  std::unique_ptr<Client> c(new Client(std::move(options), ctx, std::move(own)));
  // seq starts from the clock so a restarted client with the same id never collides with
  // cached replies of its previous run.
  c->next_seq_ = static_cast<uint64_t>(std::chrono::duration_cast<std::chrono::microseconds>(
                     std::chrono::system_clock::now().time_since_epoch()).count());
  MAPKEEP_RETURN_IF_ERROR(c->Reconnect());
  return c;
}

Status Client::Reconnect() {
  socket_.reset();
  try {
    socket_ = std::make_unique<zmq::socket_t>(*ctx_, zmq::socket_type::dealer);
    socket_->set(zmq::sockopt::linger, 0);
    MAPKEEP_RETURN_IF_ERROR(ApplyClientCurve(*socket_, options_));
    socket_->connect(options_.endpoint);
  } catch (const zmq::error_t& e) {
    socket_.reset();
    return Status::InvalidArgument("cannot connect to '" + options_.endpoint + "': " + e.what());
  }
  return Status::Ok();
}

Result<Reply> Client::Call(const std::string& type, nlohmann::json args, std::vector<std::string> payload) {
  last_error_code_.reset();
  if (!args.is_object()) args = nlohmann::json::object();
  const uint64_t seq = next_seq_++;
  args["client"] = options_.client_id;
  args["seq"] = seq;
  Message m{type, std::move(args), std::move(payload)};
  MAPKEEP_ASSIGN_OR_RETURN(Frames frames, Encode(m));
  for (int attempt = 0; attempt <= options_.retries; ++attempt) {
    if (!socket_) MAPKEEP_RETURN_IF_ERROR(Reconnect());
    MAPKEEP_RETURN_IF_ERROR(SendFrames(*socket_, frames));
    auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(options_.timeout_ms);
    while (true) {
      auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) break;
      zmq::pollitem_t item{static_cast<void*>(*socket_), 0, ZMQ_POLLIN, 0};
      int rc = 0;
      try {
        rc = zmq::poll(&item, 1, left);
      } catch (const zmq::error_t& e) {
        if (e.num() == EINTR) continue;
        return Status::IoError(std::string("zmq poll: ") + e.what());
      }
      if (rc <= 0 || !(item.revents & ZMQ_POLLIN)) continue;
      Frames in;
      bool too_many = false;
      if (!RecvFrames(*socket_, &in, 3 + kMaxPayloadFrames, &too_many) || too_many) continue;
      DecodeResult d = Decode(in, kMaxReplyHeaderBytes);
      if (!d.ok() || d.seq != seq) continue;  // stale reply of an earlier attempt, or junk
      const Message& r = *d.message;
      if (r.type == "ok") {
        Reply rep;
        auto it = r.header.find("result");
        rep.result = it != r.header.end() ? *it : nlohmann::json::object();
        rep.payload = r.payload;
        return rep;
      }
      if (r.type == "error") {
        std::string code = "INTERNAL", msg = "malformed error reply";
        auto e = r.header.find("error");
        if (e != r.header.end() && e->is_object()) {
          if (e->contains("code") && (*e)["code"].is_string()) code = (*e)["code"].get<std::string>();
          if (e->contains("message") && (*e)["message"].is_string()) msg = (*e)["message"].get<std::string>();
        }
        auto ec = ErrorCodeFromName(code).value_or(ErrorCode::kInternal);
        last_error_code_ = ec;
        return Status(StatusCodeFromError(ec), code + ": " + msg);
      }
    }
    // Lazy Pirate: drop the socket (and its queued request), reconnect, resend.
    socket_.reset();
  }
  last_error_code_ = ErrorCode::kUnavailable;
  return Status(StatusCode::kUnsupported,
                "UNAVAILABLE: no reply from " + options_.endpoint + " after " +
                    std::to_string(options_.retries + 1) + " attempts of " + std::to_string(options_.timeout_ms) + " ms");
}

Result<std::unique_ptr<EventSubscriber>> EventSubscriber::Connect(const std::string& endpoint,
                                                                  const std::vector<std::string>& topics,
                                                                  const ClientOptions& keys,
                                                                  zmq::context_t* ctx) {
  auto sub = std::unique_ptr<EventSubscriber>(new EventSubscriber());
  if (!ctx) {
    sub->own_ctx_ = std::make_unique<zmq::context_t>(1);
    ctx = sub->own_ctx_.get();
  }
  try {
    sub->socket_ = std::make_unique<zmq::socket_t>(*ctx, zmq::socket_type::sub);
    sub->socket_->set(zmq::sockopt::linger, 0);
    MAPKEEP_RETURN_IF_ERROR(ApplyClientCurve(*sub->socket_, keys));
    if (topics.empty()) sub->socket_->set(zmq::sockopt::subscribe, "");
    for (const auto& t : topics) sub->socket_->set(zmq::sockopt::subscribe, t);
    sub->socket_->connect(endpoint);
  } catch (const zmq::error_t& e) {
    return Status::InvalidArgument("cannot subscribe to '" + endpoint + "': " + e.what());
  }
  return sub;
}

std::optional<Event> EventSubscriber::Next(int timeout_ms) {
  auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (true) {
    auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return std::nullopt;
    zmq::pollitem_t item{static_cast<void*>(*socket_), 0, ZMQ_POLLIN, 0};
    int rc = 0;
    try {
      rc = zmq::poll(&item, 1, left);
    } catch (const zmq::error_t&) {
      continue;
    }
    if (rc <= 0) continue;
    Frames f;
    bool too_many = false;
    if (!RecvFrames(*socket_, &f, 8, &too_many) || too_many || f.size() != 4) continue;
    Frames body(f.begin() + 1, f.end());
    DecodeResult d = Decode(body);
    if (!d.ok()) continue;
    return Event{f[0], d.message->type, d.message->header};
  }
}

}  // namespace mapkeep::proto
