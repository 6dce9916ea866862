#pragma once
// MCAP reader (https://mcap.dev/spec, format version 0) for rosbag2 recordings.
//
// Reads the data section linearly: Header, Schema, Channel, Message, Chunk (compression
// "zstd", "lz4" (LZ4 frame) or "" = none; uncompressed_crc checked when nonzero), Message
// Index, Data End (data_section_crc checked when nonzero). The Summary section (Chunk Index,
// Statistics, ...) is optional and not needed; the Footer's summary_crc is checked when
// nonzero. Messages outside chunks are read too. The magic is checked at both ends. Records of
// unknown opcode are skipped (the spec reserves them). Errors name the record and its byte
// offset: truncated record, truncated chunk, unknown compression, CRC mismatch, a message on an
// undeclared channel.

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/common/status.h"
#include "core/io/rosbag.h"

namespace mapkeep::io::mcap {

inline constexpr uint8_t kMagic[8] = {0x89, 'M', 'C', 'A', 'P', 0x30, '\r', '\n'};

enum Opcode : uint8_t {
  kHeader = 0x01,
  kFooter = 0x02,
  kSchema = 0x03,
  kChannel = 0x04,
  kMessage = 0x05,
  kChunk = 0x06,
  kMessageIndex = 0x07,
  kChunkIndex = 0x08,
  kAttachment = 0x09,
  kAttachmentIndex = 0x0A,
  kStatistics = 0x0B,
  kMetadata = 0x0C,
  kMetadataIndex = 0x0D,
  kSummaryOffset = 0x0E,
  kDataEnd = 0x0F,
};

/// Parses a whole MCAP file held in memory; `name` is used in messages.
Result<bag::Bag> ParseMcap(const uint8_t* data, size_t size, const std::string& name);
Result<bag::Bag> ReadMcap(const std::string& path);

/// Streams the file's messages: topics (channels, in declaration order) are appended to
/// *topics as they are declared, and fn is called for each message in file order, its data
/// valid during the call (chunks are decompressed one at a time). The same checks as ParseMcap.
Status ForEachMessage(const uint8_t* data, size_t size, const std::string& name,
                      std::vector<bag::Topic>* topics, const bag::MessageFn& fn);

/// An MCAP file as a MessageSource (mapped once; every pass re-reads and re-checks it).
Result<std::unique_ptr<bag::MessageSource>> OpenMcapSource(const std::string& path);

/// CRC-32 (ISO-HDLC / zlib polynomial 0xEDB88320), as MCAP uses; `crc` continues a running value.
uint32_t Crc32(const uint8_t* data, size_t size, uint32_t crc = 0);

}  // namespace mapkeep::io::mcap
