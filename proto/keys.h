#pragma once
// CURVE key pairs and key files (docs/protocol.md "Security"). Keys are Z85 strings (40 chars).
//   NAME.key  {"public_key": "...", "secret_key": "..."}  (mode 0600)
//   NAME.pub  {"public_key": "..."}

#include <string>

#include "core/common/status.h"

namespace mapkeep::proto {

struct KeyPair {
  std::string public_key;  // Z85, 40 chars
  std::string secret_key;  // Z85, 40 chars; empty for a public-only key file
};

/// A fresh key pair (libzmq's zmq_curve_keypair); Unsupported when libzmq lacks CURVE.
Result<KeyPair> GenerateKeyPair();
/// True for a 40-character Z85 string that decodes to 32 bytes.
bool IsValidZ85Key(const std::string& key);
/// Writes base + ".key" (0600) and base + ".pub". Refuses to overwrite an existing file.
Status WriteKeyFiles(const std::string& base, const KeyPair& keys);
/// Reads a .key or .pub file. A .key file's public key must match its secret key.
Result<KeyPair> ReadKeyFile(const std::string& path);

}  // namespace mapkeep::proto
