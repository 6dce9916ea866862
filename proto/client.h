#pragma once
// The synchronous mapkeep client (docs/protocol.md "Client behaviour"): one DEALER socket,
// Lazy Pirate retries (timeout -> reconnect -> resend the same (client, seq)), optional CURVE.
// And EventSubscriber: a SUB socket on the server's event endpoint.
//
// Thread safety: a Client or EventSubscriber is used by one thread at a time (it owns a socket).
// Several may share one zmq::context_t (pass it in), which is thread-safe.

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <zmq.hpp>

#include "core/common/status.h"
#include "proto/keys.h"
#include "proto/wire.h"

namespace mapkeep::proto {

struct ClientOptions {
  std::string endpoint;          // tcp://HOST:PORT of the server's ROUTER
  std::string client_id;         // empty: "<hostname>/<pid>-<random>"
  int timeout_ms = 5000;         // per attempt
  int retries = 3;               // resends after the first attempt
  std::optional<KeyPair> client_keys;  // CURVE: our key pair ...
  std::string server_public_key;       // ... and the server's public key (Z85)
};

struct Reply {
  nlohmann::json result;
  std::vector<std::string> payload;
};

class Client {
 public:
  /// `ctx` may be null: the client then owns a context of its own.
  static Result<std::unique_ptr<Client>> Connect(ClientOptions options, zmq::context_t* ctx = nullptr);
  ~Client();

  /// Sends a request (client and seq are added to `args`) and waits for its reply. A server
  /// error comes back as a Status whose message starts with the stable code ("NOT_FOUND: ...");
  /// last_error_code() then holds it. No reply after all retries: UNAVAILABLE.
  Result<Reply> Call(const std::string& type, nlohmann::json args = nlohmann::json::object(),
                     std::vector<std::string> payload = {});

  std::optional<ErrorCode> last_error_code() const { return last_error_code_; }
  const std::string& client_id() const { return options_.client_id; }
  const ClientOptions& options() const { return options_; }

 private:
  Client(ClientOptions options, zmq::context_t* ctx, std::unique_ptr<zmq::context_t> own);
  Status Reconnect();

  ClientOptions options_;
  std::unique_ptr<zmq::context_t> own_ctx_;
  zmq::context_t* ctx_;
  std::unique_ptr<zmq::socket_t> socket_;
  uint64_t next_seq_ = 1;
  std::optional<ErrorCode> last_error_code_;
};

struct Event {
  std::string topic;
  std::string type;  // "job" or "version"
  nlohmann::json body;
};

class EventSubscriber {
 public:
  /// topics: prefixes such as "job/12/" or "map/site/"; empty list = everything.
  static Result<std::unique_ptr<EventSubscriber>> Connect(const std::string& endpoint,
                                                          const std::vector<std::string>& topics,
                                                          const ClientOptions& keys,
                                                          zmq::context_t* ctx = nullptr);
  /// Next well-formed event within timeout_ms; nullopt on timeout. Malformed events are skipped.
  std::optional<Event> Next(int timeout_ms);

 private:
  std::unique_ptr<zmq::context_t> own_ctx_;
  std::unique_ptr<zmq::socket_t> socket_;
};

/// Applies CURVE client options to a socket (no-op without keys).
Status ApplyClientCurve(zmq::socket_t& s, const ClientOptions& o);

/// Frames <-> zmq messages.
Status SendFrames(zmq::socket_t& s, const Frames& frames, bool dontwait = false);
/// Receives one multipart message; caps the number of frames kept at `max_frames` (further
/// frames are drained and reported by setting *too_many).
bool RecvFrames(zmq::socket_t& s, Frames* out, size_t max_frames, bool* too_many);

}  // namespace mapkeep::proto
