// Local-store-only verbs: fsck, gc, import (they open the store directory directly).

#include <iostream>
#include <memory>

#include "client/cli.h"
#include "core/io/cloud_io.h"
#include "storage/map_store.h"
#include "storage/store_json.h"

namespace mapkeep::cli {
namespace {

using nlohmann::json;

Result<std::unique_ptr<storage::MapStore>> OpenLocal(const Globals& g, const char* verb) {
  if (g.store.empty()) {
    return Status::InvalidArgument(std::string(verb) +
                                   " works on a local store only: give --store DIR");
  }
  storage::StoreOptions o;
  o.postgres_conninfo = g.postgres;  // a multi-node store: --store is its shared blob directory
  o.postgres.node_id = "mapkeep-cli";
  return storage::MapStore::Open(g.store, o);
}

void SetupFsck(CLI::App& app, Globals& g) {
  auto quick = std::make_shared<bool>(false);
  auto* cmd = app.add_subcommand("fsck", "verify every blob checksum, reference and the metadata");
  cmd->add_flag("--quick", *quick, "check blob existence and headers only");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([quick, &g] {
    auto store = OpenLocal(g, "fsck");
    if (!store.ok()) Exit(PrintError(g, store.status()));
    auto r = (*store)->Fsck(!*quick);
    if (!r.ok()) Exit(PrintError(g, r.status()));
    if (g.json) {
      PrintJson(storage::json_api::FsckToJson(*r));
    } else {
      std::cout << (r->ok() ? "clean" : "PROBLEMS FOUND") << ": " << r->blobs_checked
                << " blobs (" << HumanBytes(static_cast<double>(r->bytes_checked))
                << ") checked, " << r->references << " references, " << r->orphan_blobs.size()
                << " orphan blobs (" << HumanBytes(static_cast<double>(r->orphan_bytes))
                << ", reclaimable by gc)\n";
      for (const auto& e : r->errors) std::cout << "error: " << e << "\n";
    }
    Exit(r->ok() ? 0 : 1);
  });
}

void SetupGc(CLI::App& app, Globals& g) {
  auto grace = std::make_shared<int64_t>(-1);
  auto* cmd = app.add_subcommand("gc", "remove unreferenced blobs and expired sessions");
  cmd->add_option("--grace", *grace,
                  "keep unreferenced blobs younger than this many seconds (default 3600)");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([grace, &g] {
    auto store = OpenLocal(g, "gc");
    if (!store.ok()) Exit(PrintError(g, store.status()));
    auto r = (*store)->Gc(*grace);
    if (!r.ok()) Exit(PrintError(g, r.status()));
    if (g.json) {
      PrintJson(storage::json_api::GcToJson(*r));
    } else {
      std::cout << "removed " << r->blobs_removed << " blobs ("
                << HumanBytes(static_cast<double>(r->bytes_removed)) << "), kept "
                << r->orphans_kept << " young orphans, removed " << r->sessions_removed
                << " expired sessions\n";
    }
    Exit(0);
  });
}

void SetupImport(CLI::App& app, Globals& g) {
  struct Opts {
    std::string name, file, message = "import", author;
    double tile_size_m = 0;
    std::string metadata = "{}";
  };
  auto o = std::make_shared<Opts>();
  auto* cmd = app.add_subcommand("import", "create a map whose version 1 is a map file");
  cmd->add_option("name", o->name, "new map name")->required();
  cmd->add_option("file", o->file, "map file (.pcd .ply .las .bin), map frame")->required();
  cmd->add_option("--tile-size", o->tile_size_m, "tile size in metres (default 25)");
  cmd->add_option("--message", o->message, "version message");
  cmd->add_option("--author", o->author, "who (default: $USER)");
  cmd->add_option("--metadata", o->metadata, "free-form JSON object");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] {
    json meta = json::parse(o->metadata, nullptr, false);
    if (meta.is_discarded() || !meta.is_object()) {
      Exit(PrintError(g, Status::InvalidArgument("--metadata is not a JSON object")));
    }
    auto store = OpenLocal(g, "import");
    if (!store.ok()) Exit(PrintError(g, store.status()));
    ProgressBar bar(g, "import");
    bar.Update(0.0, "reading " + o->file);
    io::ReadReport report;
    auto cloud = io::ReadCloud(o->file, &report);
    if (!cloud.ok()) Exit(PrintError(g, cloud.status()));
    bar.Update(0.4, "writing tiles");
    storage::VersionMeta vm;
    vm.message = o->message;
    const char* user = std::getenv("USER");
    vm.author = !o->author.empty() ? o->author : (user ? user : "operator");
    auto r = (*store)->ImportMap(o->name, *cloud, o->tile_size_m, vm, "map", meta.dump());
    if (!r.ok()) Exit(PrintError(g, r.status()));
    bar.Finish();
    auto v = (*store)->GetVersion(o->name, r->version);
    if (!v.ok()) Exit(PrintError(g, v.status()));
    json doc = storage::json_api::VersionToJson(o->name, *v, {});
    doc["dropped_non_finite"] = report.dropped_non_finite;
    doc["bytes_written"] = r->bytes_written;
    if (g.json) {
      PrintJson(doc);
    } else {
      std::cout << "imported " << cloud->size() << " points into " << o->name << " v"
                << r->version << " (" << r->tiles_changed << " tiles, "
                << HumanBytes(static_cast<double>(r->bytes_written)) << ")";
      if (report.dropped_non_finite) std::cout << "; dropped " << report.dropped_non_finite << " non-finite points";
      std::cout << "\n";
    }
    Exit(0);
  });
}

const Registration kFsck("store-10-fsck", SetupFsck);
const Registration kGc("store-11-gc", SetupGc);
const Registration kImport("store-12-import", SetupImport);

}  // namespace
}  // namespace mapkeep::cli
