# proto: the ZeroMQ wire contract (docs/protocol.md): framing, error codes, checksums, the
# session archive, CURVE key files and the synchronous client.
mapkeep_add_library(mapkeep_proto
  SOURCES wire.cpp checksum.cpp session_archive.cpp keys.cpp client.cpp
  DEPS mapkeep_common cppzmq nlohmann_json::nlohmann_json)
