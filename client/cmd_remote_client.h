#pragma once
// Shared by the remote commands (cmd_remote_*.cpp) and RemoteMapService: a protocol client
// built from the global options --server, --key, --server-key.

#include <memory>

#include "client/cli.h"
#include "proto/client.h"

namespace mapkeep::cli {

/// Options for proto::Client from the globals (reads the key files). InvalidArgument when
/// --server is missing or a key file is unreadable.
Result<proto::ClientOptions> RemoteOptions(const Globals& g);
Result<std::unique_ptr<proto::Client>> ConnectRemote(const Globals& g);

}  // namespace mapkeep::cli
