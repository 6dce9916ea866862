#pragma once
// mapkeepd's server (docs/protocol.md). Threads and sockets (one zmq context per Server; each
// socket is created, used and closed by exactly one thread):
//   frontend thread: ROUTER (clients), PUB (events), PULL inproc://events (from workers),
//                    PUB inproc://wake (tells idle workers that a job was queued);
//                    decodes requests, answers quick ones itself (uploads, queries), caches
//                    replies per (client, seq);
//   worker threads:  claim jobs from the persistent queue (Backend), run the JobRunner, PUSH
//                    progress events to the frontend, SUB inproc://wake;
//   ZAP thread:      REP inproc://zeromq.zap.01, CURVE allow-list with roles (only with keys).
// Every poll has a finite timeout; Stop() (SIGTERM) ends the loops: a running job stops at its
// next stage boundary and is re-queued (it finishes after the restart).
//
// Durability (Titanic): upload_commit replies only after the session file and the job are
// durable; on Start, jobs left running by a dead process are re-queued.

#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <spdlog/logger.h>
#include <zmq.hpp>

#include "daemon/backend.h"
#include "daemon/config.h"
#include "daemon/runner.h"

namespace mapkeep::daemon {

class Server {
 public:
  /// Binds the sockets (":0" or ":*" in an endpoint picks a free port), re-queues running jobs
  /// and starts the threads. `backend` is not owned and must outlive the server.
  static Result<std::unique_ptr<Server>> Start(const ServerConfig& config, Backend* backend,
                                               JobRunner runner, std::shared_ptr<spdlog::logger> log);
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Ends all threads (idempotent). Running jobs are re-queued at their next stage boundary.
  void Stop();

  /// The bound endpoints (actual ports).
  const std::string& frontend_endpoint() const { return frontend_endpoint_; }
  const std::string& events_endpoint() const { return events_endpoint_; }
  /// The server's CURVE public key (empty without CURVE).
  const std::string& public_key() const { return public_key_; }
  bool curve() const { return !public_key_.empty(); }

 private:
  Server() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::string frontend_endpoint_, events_endpoint_, public_key_;
};

/// A logger for mapkeepd: console (stderr) plus a rotating file when `file` is set.
std::shared_ptr<spdlog::logger> MakeLogger(const ServerConfig& config);

}  // namespace mapkeep::daemon
