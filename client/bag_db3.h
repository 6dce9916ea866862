#pragma once
// rosbag2 recordings for the client: the sqlite3 storage (.db3, rosbag2 schema versions 1-4:
// tables topics(id, name, type, serialization_format, ...) and messages(id, topic_id,
// timestamp, data)) read with SQLite, and OpenBag, which takes what a user points at — a bag
// directory (metadata.yaml + its relative_file_paths), a .db3 or an .mcap file — and returns the
// messages of every file of the bag (io::bag::Bag, core/io/rosbag.h).
//
// This lives in client/ because core may not link SQLite (docs/ARCHITECTURE.md).

#include <cstdint>
#include <memory>
#include <string>

#include "core/common/status.h"
#include "core/io/rosbag.h"

namespace mapkeep::cli {

/// One .db3 file. `schema_version` (optional out) is the rosbag2 schema version found
/// (the `schema` table for 3+, else 2 when topics has offered_qos_profiles, else 1).
Result<io::bag::Bag> ReadDb3(const std::string& path, int* schema_version = nullptr);
/// The same from bytes in memory (sqlite3_deserialize; for fuzzing). `name` is for messages.
Result<io::bag::Bag> ParseDb3(const uint8_t* data, size_t size, const std::string& name,
                              int* schema_version = nullptr);

/// A .db3 file as a MessageSource: topics and counts read once; each pass is one query.
Result<std::unique_ptr<io::bag::MessageSource>> OpenDb3Source(const std::string& path);

/// True when `path` looks like a bag: a directory with metadata.yaml or *.db3 / *.mcap files,
/// or a .db3 / .mcap file.
bool LooksLikeBag(const std::string& path);
/// Opens a bag directory or file (see above). Errors name the file.
Result<io::bag::Bag> OpenBag(const std::string& path);
/// The same without loading the messages: every file of the bag as one MessageSource (topics
/// merged by name, files in metadata.yaml order). What import-bag and upload use.
Result<std::unique_ptr<io::bag::MessageSource>> OpenBagSource(const std::string& path);

}  // namespace mapkeep::cli
