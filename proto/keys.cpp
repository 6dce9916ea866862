#include "proto/keys.h"

#include <fcntl.h>
#include <unistd.h>

#include <cstring>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>
#include <zmq.h>

namespace mapkeep::proto {
namespace {

Status WriteFileExclusive(const std::string& path, const std::string& bytes, mode_t mode) {
  int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, mode);
  if (fd < 0) return Status::IoError(path + ": " + std::strerror(errno));
  size_t done = 0;
  while (done < bytes.size()) {
    ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      ::close(fd);
      return Status::IoError(path + ": " + std::strerror(errno));
    }
    done += static_cast<size_t>(n);
  }
  ::fsync(fd);
  ::close(fd);
  return Status::Ok();
}

}  // namespace

Result<KeyPair> GenerateKeyPair() {
  char pub[41] = {0}, sec[41] = {0};
  if (zmq_curve_keypair(pub, sec) != 0)
    return Status::Unsupported(std::string("CURVE key generation failed: ") + zmq_strerror(zmq_errno()));
  return KeyPair{pub, sec};
}

bool IsValidZ85Key(const std::string& key) {
  if (key.size() != 40) return false;
  uint8_t out[32];
  return zmq_z85_decode(out, key.c_str()) != nullptr;
}

Status WriteKeyFiles(const std::string& base, const KeyPair& keys) {
  nlohmann::json sec = {{"public_key", keys.public_key}, {"secret_key", keys.secret_key}};
  nlohmann::json pub = {{"public_key", keys.public_key}};
  MAPKEEP_RETURN_IF_ERROR(WriteFileExclusive(base + ".key", sec.dump(2) + "\n", 0600));
  return WriteFileExclusive(base + ".pub", pub.dump(2) + "\n", 0644);
}

Result<KeyPair> ReadKeyFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return Status::NotFound(path + ": cannot open key file");
  std::stringstream ss;
  ss << in.rdbuf();
  std::string text = ss.str();
  auto j = nlohmann::json::parse(text, nullptr, false);
  if (j.is_discarded() || !j.is_object()) return Status::InvalidArgument(path + ": not a JSON key file");
  KeyPair k;
  if (!j.contains("public_key") || !j["public_key"].is_string())
    return Status::InvalidArgument(path + ": no public_key");
  k.public_key = j["public_key"].get<std::string>();
  if (!IsValidZ85Key(k.public_key)) return Status::InvalidArgument(path + ": public_key is not a 40-char Z85 key");
  if (j.contains("secret_key")) {
    if (!j["secret_key"].is_string()) return Status::InvalidArgument(path + ": secret_key is not a string");
    k.secret_key = j["secret_key"].get<std::string>();
    if (!IsValidZ85Key(k.secret_key)) return Status::InvalidArgument(path + ": secret_key is not a 40-char Z85 key");
    char derived[41] = {0};
    if (zmq_curve_public(derived, k.secret_key.c_str()) != 0 || k.public_key != derived)
      return Status::InvalidArgument(path + ": public_key does not match secret_key");
  }
  return k;
}

}  // namespace mapkeep::proto
