// rosbag2 sqlite3 storage and bag directories (bag_db3.h).

#include "client/bag_db3.h"

#include <sqlite3.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

#include "core/io/mcap.h"

namespace mapkeep::cli {
namespace {

namespace fs = std::filesystem;

struct DbCloser {
  void operator()(sqlite3* db) const { sqlite3_close_v2(db); }
};
struct StmtCloser {
  void operator()(sqlite3_stmt* s) const { sqlite3_finalize(s); }
};
using Db = std::unique_ptr<sqlite3, DbCloser>;
using Stmt = std::unique_ptr<sqlite3_stmt, StmtCloser>;

Status SqlError(const std::string& name, sqlite3* db, const std::string& what) {
  const int code = sqlite3_errcode(db);
  std::string msg = name + ": " + what + ": " + sqlite3_errmsg(db);
  if (code == SQLITE_NOTADB) msg = name + ": not an SQLite database (not a rosbag2 .db3 file)";
  if (code == SQLITE_CORRUPT) msg = name + ": the SQLite database is corrupt (" + what + ")";
  return Status::InvalidArgument(msg);
}

Result<Stmt> Prepare(sqlite3* db, const std::string& name, const std::string& sql) {
  sqlite3_stmt* s = nullptr;
  if (sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr) != SQLITE_OK)
    return SqlError(name, db, "cannot run '" + sql + "'");
  return Stmt(s);
}

bool HasTable(sqlite3* db, const char* table) {
  sqlite3_stmt* s = nullptr;
  if (sqlite3_prepare_v2(db, "SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", -1, &s,
                         nullptr) != SQLITE_OK)
    return false;
  Stmt guard(s);
  sqlite3_bind_text(s, 1, table, -1, SQLITE_STATIC);
  return sqlite3_step(s) == SQLITE_ROW;
}

bool HasColumn(sqlite3* db, const char* table, const char* column) {
  sqlite3_stmt* s = nullptr;
  const std::string sql = std::string("PRAGMA table_info(") + table + ")";
  if (sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr) != SQLITE_OK) return false;
  Stmt guard(s);
  while (sqlite3_step(s) == SQLITE_ROW) {
    const auto* n = sqlite3_column_text(s, 1);
    if (n && std::string(reinterpret_cast<const char*>(n)) == column) return true;
  }
  return false;
}

std::string Text(sqlite3_stmt* s, int col) {
  const auto* t = sqlite3_column_text(s, col);
  return t ? std::string(reinterpret_cast<const char*>(t),
                         static_cast<size_t>(sqlite3_column_bytes(s, col)))
           : std::string();
}

Result<io::bag::Bag> ReadOpenDb(sqlite3* db, const std::string& name, int* schema_version) {
  if (!HasTable(db, "topics") || !HasTable(db, "messages")) {
    // A page-level problem shows up as an error on the first query; report it as such.
    if (sqlite3_errcode(db) == SQLITE_NOTADB || sqlite3_errcode(db) == SQLITE_CORRUPT)
      return SqlError(name, db, "reading the schema");
    return Status::InvalidArgument(name +
                                   ": not a rosbag2 sqlite3 bag (no topics and messages "
                                   "tables)");
  }
  int version = HasColumn(db, "topics", "offered_qos_profiles") ? 2 : 1;
  if (HasTable(db, "schema")) {
    MAPKEEP_ASSIGN_OR_RETURN(Stmt s, Prepare(db, name, "SELECT schema_version FROM schema"));
    if (sqlite3_step(s.get()) == SQLITE_ROW) version = sqlite3_column_int(s.get(), 0);
  }
  if (schema_version) *schema_version = version;
  if (version < 1 || version > 4)
    return Status::Unsupported(name + ": rosbag2 sqlite3 schema version " +
                               std::to_string(version) + " (supported: 1-4)");
  io::bag::Bag bag;
  bag.path = name;
  bag.storage = "sqlite3";
  std::vector<std::pair<int64_t, uint32_t>> ids;  // db topic id -> index
  {
    MAPKEEP_ASSIGN_OR_RETURN(
        Stmt s,
        Prepare(db, name, "SELECT id, name, type, serialization_format FROM topics ORDER BY id"));
    int rc;
    while ((rc = sqlite3_step(s.get())) == SQLITE_ROW) {
      io::bag::Topic t;
      t.name = Text(s.get(), 1);
      t.type = Text(s.get(), 2);
      t.serialization = Text(s.get(), 3);
      ids.push_back({sqlite3_column_int64(s.get(), 0), static_cast<uint32_t>(bag.topics.size())});
      bag.topics.push_back(std::move(t));
    }
    if (rc != SQLITE_DONE) return SqlError(name, db, "reading topics");
  }
  std::sort(ids.begin(), ids.end());
  MAPKEEP_ASSIGN_OR_RETURN(
      Stmt s,
      Prepare(db, name, "SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id"));
  int rc;
  size_t row = 0;
  while ((rc = sqlite3_step(s.get())) == SQLITE_ROW) {
    const int64_t tid = sqlite3_column_int64(s.get(), 0);
    auto it = std::lower_bound(ids.begin(), ids.end(), std::make_pair(tid, uint32_t{0}));
    if (it == ids.end() || it->first != tid)
      return Status::InvalidArgument(name + ": message row " + std::to_string(row) +
                                     " refers to topic id " + std::to_string(tid) +
                                     ", which the topics table does not have");
    io::bag::Message m;
    m.topic = it->second;
    m.log_time_ns = sqlite3_column_int64(s.get(), 1);
    const auto* b = static_cast<const uint8_t*>(sqlite3_column_blob(s.get(), 2));
    const int n = sqlite3_column_bytes(s.get(), 2);
    if (b && n > 0) m.data.assign(b, b + n);
    bag.messages.push_back(std::move(m));
    ++row;
  }
  if (rc != SQLITE_DONE) return SqlError(name, db, "reading messages");
  bag.Finish();
  return bag;
}

std::string Ext(const std::string& p) {
  std::string e = fs::path(p).extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return std::tolower(c); });
  return e;
}

// metadata.yaml: storage_identifier and relative_file_paths (the only keys needed).
struct BagMetadata {
  std::string storage;
  std::vector<std::string> files;
};

Result<BagMetadata> ReadBagMetadata(const std::string& path) {
  std::ifstream in(path);
  if (!in) return Status::IoError(path + ": cannot open");
  BagMetadata m;
  std::string line;
  bool in_files = false;
  size_t files_indent = 0;
  while (std::getline(in, line)) {
    const size_t ind = line.find_first_not_of(' ');
    if (ind == std::string::npos) continue;
    std::string t = line.substr(ind);
    while (!t.empty() && (t.back() == '\r' || t.back() == ' ')) t.pop_back();
    if (in_files) {
      if (t.rfind("- ", 0) == 0 && ind >= files_indent) {
        std::string f = t.substr(2);
        if (f.size() >= 2 && (f.front() == '"' || f.front() == '\'')) f = f.substr(1, f.size() - 2);
        m.files.push_back(f);
        continue;
      }
      in_files = false;
    }
    if (t.rfind("storage_identifier:", 0) == 0) {
      m.storage = t.substr(19);
      m.storage.erase(0, m.storage.find_first_not_of(' '));
    } else if (t == "relative_file_paths:") {
      in_files = true;
      files_indent = ind;
    }
  }
  return m;
}

}  // namespace

Result<io::bag::Bag> ReadDb3(const std::string& path, int* schema_version) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return Status::NotFound(path + ": no such file");
  sqlite3* raw = nullptr;
  const int rc = sqlite3_open_v2(path.c_str(), &raw, SQLITE_OPEN_READONLY, nullptr);
  Db db(raw);
  if (rc != SQLITE_OK) return SqlError(path, raw, "cannot open");
  return ReadOpenDb(db.get(), path, schema_version);
}

Result<io::bag::Bag> ParseDb3(const uint8_t* data, size_t size, const std::string& name,
                              int* schema_version) {
  sqlite3* raw = nullptr;
  if (sqlite3_open_v2(":memory:", &raw, SQLITE_OPEN_READWRITE, nullptr) != SQLITE_OK) {
    sqlite3_close_v2(raw);
    return Status::Internal(name + ": cannot open an in-memory SQLite database");
  }
  Db db(raw);
  if (size == 0) return Status::InvalidArgument(name + ": empty file (not a rosbag2 .db3 file)");
  auto* copy = static_cast<unsigned char*>(sqlite3_malloc64(size));
  if (!copy) return Status::ResourceExhausted(name + ": out of memory");
  std::memcpy(copy, data, size);
  if (sqlite3_deserialize(db.get(), "main", copy, static_cast<sqlite3_int64>(size),
                          static_cast<sqlite3_int64>(size),
                          SQLITE_DESERIALIZE_FREEONCLOSE | SQLITE_DESERIALIZE_READONLY) !=
      SQLITE_OK)
    return SqlError(name, db.get(), "cannot load");
  return ReadOpenDb(db.get(), name, schema_version);
}

bool LooksLikeBag(const std::string& path) {
  std::error_code ec;
  if (fs::is_regular_file(path, ec)) {
    const std::string e = Ext(path);
    return e == ".db3" || e == ".mcap";
  }
  if (!fs::is_directory(path, ec)) return false;
  if (fs::is_regular_file(fs::path(path) / "session.json", ec)) return false;
  if (fs::is_regular_file(fs::path(path) / "metadata.yaml", ec)) return true;
  for (auto it = fs::directory_iterator(path, ec); !ec && it != fs::directory_iterator();
       it.increment(ec)) {
    const std::string e = Ext(it->path().string());
    if (e == ".db3" || e == ".mcap") return true;
  }
  return false;
}

namespace {

// The files of a bag (a directory with metadata.yaml or *.db3 / *.mcap, or one file).
Result<std::vector<std::string>> BagFiles(const std::string& path) {
  std::error_code ec;
  std::vector<std::string> files;
  if (fs::is_regular_file(path, ec)) {
    files.push_back(path);
    return files;
  }
  if (!fs::is_directory(path, ec))
    return Status::NotFound(path + ": no such bag directory or file");
  const std::string meta = path + "/metadata.yaml";
  if (fs::is_regular_file(meta, ec)) {
    MAPKEEP_ASSIGN_OR_RETURN(BagMetadata m, ReadBagMetadata(meta));
    if (!m.storage.empty() && m.storage != "sqlite3" && m.storage != "mcap")
      return Status::Unsupported(meta + ": storage_identifier '" + m.storage +
                                 "' (supported: sqlite3, mcap)");
    for (const auto& f : m.files) files.push_back(path + "/" + f);
  }
  if (files.empty()) {
    for (auto it = fs::directory_iterator(path, ec); !ec && it != fs::directory_iterator();
         it.increment(ec)) {
      const std::string e = Ext(it->path().string());
      if (e == ".db3" || e == ".mcap") files.push_back(it->path().string());
    }
    std::sort(files.begin(), files.end());
  }
  if (files.empty())
    return Status::InvalidArgument(path +
                                   ": not a rosbag2 directory (no metadata.yaml, .db3 or .mcap)");
  for (const auto& f : files) {
    const std::string e = Ext(f);
    if (e != ".db3" && e != ".mcap")
      return Status::Unsupported(f + ": unknown bag file type (expected .db3 or .mcap)");
  }
  return files;
}

class Db3Source : public io::bag::MessageSource {
 public:
  Db3Source(std::string path, Db db) : path_(std::move(path)), db_(std::move(db)) {}
  Status Index() {
    int version = 0;
    (void)version;
    if (!HasTable(db_.get(), "topics") || !HasTable(db_.get(), "messages"))
      return Status::InvalidArgument(path_ +
                                     ": not a rosbag2 sqlite3 bag (no topics and messages tables)");
    MAPKEEP_ASSIGN_OR_RETURN(
        Stmt s,
        Prepare(
            db_.get(), path_,
            "SELECT id, name, type, serialization_format, "
            "(SELECT COUNT(*) FROM messages WHERE topic_id = topics.id) FROM topics ORDER BY id"));
    int rc;
    while ((rc = sqlite3_step(s.get())) == SQLITE_ROW) {
      io::bag::Topic t;
      t.name = Text(s.get(), 1);
      t.type = Text(s.get(), 2);
      t.serialization = Text(s.get(), 3);
      t.message_count = static_cast<size_t>(sqlite3_column_int64(s.get(), 4));
      ids_.push_back(sqlite3_column_int64(s.get(), 0));
      topics_.push_back(std::move(t));
    }
    if (rc != SQLITE_DONE) return SqlError(path_, db_.get(), "reading topics");
    return Status::Ok();
  }
  const std::string& path() const override { return path_; }
  const std::string& storage() const override { return storage_; }
  const std::vector<io::bag::Topic>& topics() const override { return topics_; }
  Status ForEach(const std::vector<bool>& wanted, const io::bag::MessageFn& fn) const override {
    std::string in;
    for (size_t i = 0; i < topics_.size(); ++i)
      if (i < wanted.size() && wanted[i]) in += (in.empty() ? "" : ",") + std::to_string(ids_[i]);
    if (in.empty()) return Status::Ok();
    MAPKEEP_ASSIGN_OR_RETURN(
        Stmt s, Prepare(db_.get(), path_,
                        "SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN (" + in +
                            ") ORDER BY timestamp, id"));
    int rc;
    while ((rc = sqlite3_step(s.get())) == SQLITE_ROW) {
      const int64_t tid = sqlite3_column_int64(s.get(), 0);
      const auto it = std::find(ids_.begin(), ids_.end(), tid);
      if (it == ids_.end()) continue;
      io::bag::MessageView m;
      m.topic = static_cast<uint32_t>(it - ids_.begin());
      m.log_time_ns = sqlite3_column_int64(s.get(), 1);
      m.data = static_cast<const uint8_t*>(sqlite3_column_blob(s.get(), 2));
      m.size = static_cast<size_t>(sqlite3_column_bytes(s.get(), 2));
      MAPKEEP_RETURN_IF_ERROR(fn(m));
    }
    if (rc != SQLITE_DONE) return SqlError(path_, db_.get(), "reading messages");
    return Status::Ok();
  }

 private:
  std::string path_, storage_ = "sqlite3";
  Db db_;
  std::vector<io::bag::Topic> topics_;
  std::vector<int64_t> ids_;
};

// The files of one bag as one source: topics merged by name.
class MultiSource : public io::bag::MessageSource {
 public:
  MultiSource(std::string path, std::vector<std::unique_ptr<io::bag::MessageSource>> parts)
      : path_(std::move(path)), parts_(std::move(parts)) {
    for (const auto& p : parts_) {
      storage_ = p->storage();
      std::vector<uint32_t> map;
      for (const auto& t : p->topics()) {
        int at = -1;
        for (size_t i = 0; i < topics_.size(); ++i)
          if (topics_[i].name == t.name) at = static_cast<int>(i);
        if (at < 0) {
          at = static_cast<int>(topics_.size());
          topics_.push_back(t);
          topics_.back().message_count = 0;
        }
        topics_[static_cast<size_t>(at)].message_count += t.message_count;
        map.push_back(static_cast<uint32_t>(at));
      }
      maps_.push_back(std::move(map));
    }
  }
  const std::string& path() const override { return path_; }
  const std::string& storage() const override { return storage_; }
  const std::vector<io::bag::Topic>& topics() const override { return topics_; }
  Status ForEach(const std::vector<bool>& wanted, const io::bag::MessageFn& fn) const override {
    for (size_t k = 0; k < parts_.size(); ++k) {
      const auto& map = maps_[k];
      std::vector<bool> w(map.size(), false);
      for (size_t i = 0; i < map.size(); ++i) w[i] = map[i] < wanted.size() && wanted[map[i]];
      MAPKEEP_RETURN_IF_ERROR(parts_[k]->ForEach(w, [&](const io::bag::MessageView& m) {
        io::bag::MessageView v = m;
        v.topic = map[m.topic];
        return fn(v);
      }));
    }
    return Status::Ok();
  }

 private:
  std::string path_, storage_;
  std::vector<std::unique_ptr<io::bag::MessageSource>> parts_;
  std::vector<std::vector<uint32_t>> maps_;
  std::vector<io::bag::Topic> topics_;
};

}  // namespace

Result<std::unique_ptr<io::bag::MessageSource>> OpenDb3Source(const std::string& path) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return Status::NotFound(path + ": no such file");
  sqlite3* raw = nullptr;
  const int rc = sqlite3_open_v2(path.c_str(), &raw, SQLITE_OPEN_READONLY, nullptr);
  Db db(raw);
  if (rc != SQLITE_OK) return SqlError(path, raw, "cannot open");
  int version = 0;
  {
    // Validates the schema version exactly as ReadDb3 does.
    if (HasTable(db.get(), "schema")) {
      MAPKEEP_ASSIGN_OR_RETURN(Stmt s,
                               Prepare(db.get(), path, "SELECT schema_version FROM schema"));
      if (sqlite3_step(s.get()) == SQLITE_ROW) version = sqlite3_column_int(s.get(), 0);
      if (version < 1 || version > 4)
        return Status::Unsupported(path + ": rosbag2 sqlite3 schema version " +
                                   std::to_string(version) + " (supported: 1-4)");
    }
  }
  auto src = std::make_unique<Db3Source>(path, std::move(db));
  MAPKEEP_RETURN_IF_ERROR(src->Index());
  return std::unique_ptr<io::bag::MessageSource>(std::move(src));
}

Result<std::unique_ptr<io::bag::MessageSource>> OpenBagSource(const std::string& path_in) {
  std::string path = path_in;
  while (path.size() > 1 && path.back() == '/') path.pop_back();
  MAPKEEP_ASSIGN_OR_RETURN(auto files, BagFiles(path));
  std::vector<std::unique_ptr<io::bag::MessageSource>> parts;
  for (const auto& f : files) {
    Result<std::unique_ptr<io::bag::MessageSource>> one =
        Ext(f) == ".mcap" ? io::mcap::OpenMcapSource(f) : OpenDb3Source(f);
    if (!one.ok()) return one.status();
    parts.push_back(std::move(*one));
  }
  return std::unique_ptr<io::bag::MessageSource>(new MultiSource(path, std::move(parts)));
}

Result<io::bag::Bag> OpenBag(const std::string& path_in) {
  std::string path = path_in;
  while (path.size() > 1 && path.back() == '/') path.pop_back();
  MAPKEEP_ASSIGN_OR_RETURN(auto files, BagFiles(path));
  io::bag::Bag all;
  all.path = path;
  for (const auto& f : files) {
    const std::string e = Ext(f);
    Result<io::bag::Bag> one = e == ".mcap" ? io::mcap::ReadMcap(f) : ReadDb3(f);
    if (!one.ok()) return one.status();
    all.storage = one->storage;
    // Merge topics by name (split bags repeat them).
    std::vector<uint32_t> map(one->topics.size());
    for (size_t i = 0; i < one->topics.size(); ++i) {
      int at = all.FindTopic(one->topics[i].name);
      if (at < 0) {
        at = static_cast<int>(all.topics.size());
        all.topics.push_back(one->topics[i]);
      }
      map[i] = static_cast<uint32_t>(at);
    }
    for (auto& m : one->messages) {
      m.topic = map[m.topic];
      all.messages.push_back(std::move(m));
    }
  }
  all.Finish();
  return all;
}

}  // namespace mapkeep::cli
