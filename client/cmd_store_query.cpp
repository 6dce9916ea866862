// Map-store verbs written against MapService (local --store or remote --server):
// maps, create-map, versions, show, export, diff, history, rollback, tag.
// Human tables by default; --json prints the service's document unchanged.

#include <iostream>
#include <memory>
#include <sstream>

#include "client/cli.h"
#include "client/map_service.h"

namespace mapkeep::cli {
/// Export in any format (cmd_export.cpp).
Result<nlohmann::json> ExportAs(MapService& s, const std::string& map, std::optional<uint32_t> version,
                                std::optional<BBox2> bbox, const std::string& out, const std::string& format,
                                int grid_m, ProgressBar* bar);
}  // namespace mapkeep::cli

namespace mapkeep::cli {
namespace {

using nlohmann::json;

std::string Str(const json& j) {
  if (j.is_string()) return j.get<std::string>();
  if (j.is_null()) return "-";
  return j.dump();
}

// "obsolete 12, emerging 40" (non-zero classes only).
std::string Changes(const json& c) {
  std::string s;
  if (!c.is_object()) return s;
  for (const auto& [k, v] : c.items()) {
    if (!v.is_number() || v.get<uint64_t>() == 0) continue;
    if (!s.empty()) s += ", ";
    s += k + " " + std::to_string(v.get<uint64_t>());
  }
  return s.empty() ? "-" : s;
}

std::string Tags(const json& v) {
  std::string s;
  for (const auto& t : v.value("tags", json::array())) s += (s.empty() ? "" : ",") + Str(t);
  return s;
}

// Runs `fn(service)` and prints its document (json) or `human(doc)`.
int Run(const Globals& g, const std::function<Result<json>(MapService&)>& fn,
        const std::function<void(const json&)>& human) {
  auto svc = OpenMapService(g);
  if (!svc.ok()) return PrintError(g, svc.status());
  auto doc = fn(**svc);
  if (!doc.ok()) return PrintError(g, doc.status());
  if (g.json) PrintJson(*doc);
  else human(*doc);
  return 0;
}

void VersionsTable(const json& versions, bool region) {
  std::vector<std::string> header = {"version", "parent", "created", "author", "points",
                                     "tiles changed", "+points", "-points", "changes", "tags",
                                     "message"};
  Table t(header);
  for (const auto& v : versions) {
    const json& r = region && v.contains("region") ? v["region"] : v;
    t.Row({std::to_string(v.value("version", 0)), std::to_string(v.value("parent", 0)),
           Str(v["created"]), Str(v["author"]), HumanCount(v.value("points", 0.0)),
           std::to_string(r.value("tiles_changed", 0)), HumanCount(r.value("points_added", 0.0)),
           HumanCount(r.value("points_removed", 0.0)), Changes(r["changes"]), Tags(v),
           Str(v["message"])});
  }
  t.Print();
}

struct BoxOpt {
  std::vector<double> values;
  std::optional<BBox2> Get() const {
    if (values.size() != 4) return std::nullopt;
    return BBox2{values[0], values[1], values[2], values[3]};
  }
};

void AddJson(CLI::App* cmd, Globals& g) {
  cmd->add_flag("--json", g.json, "machine-readable output (the protocol's document)");
}

// ---- maps ----
void SetupMaps(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("maps", "list the maps of the store");
  AddJson(cmd, g);
  cmd->callback([&g] {
    Exit(Run(g, [](MapService& s) { return s.ListMaps(); },
             [](const json& d) {
               Table t({"name", "head", "tile size (m)", "frame", "created", "metadata"});
               for (const auto& m : d["maps"]) {
                 t.Row({Str(m["name"]), std::to_string(m.value("head", 0)),
                        Str(m["tile_size_m"]), Str(m["frame"]), Str(m["created"]),
                        m["metadata"].dump()});
               }
               t.Print();
             }));
  });
}

void SetupCreateMap(CLI::App& app, Globals& g) {
  struct Opts {
    std::string name;
    double tile_size_m = 0;
    std::string metadata = "{}";
  };
  auto o = std::make_shared<Opts>();
  auto* cmd = app.add_subcommand("create-map", "create an empty map (no version yet)");
  cmd->add_option("name", o->name, "map name (A-Z a-z 0-9 _ . -)")->required();
  cmd->add_option("--tile-size", o->tile_size_m, "tile size in metres (default 25)");
  cmd->add_option("--metadata", o->metadata, "free-form JSON object (site, CRS, notes)");
  AddJson(cmd, g);
  cmd->callback([o, &g] {
    json meta = json::parse(o->metadata, nullptr, false);
    if (meta.is_discarded() || !meta.is_object()) {
      Exit(PrintError(g, Status::InvalidArgument("--metadata is not a JSON object")));
    }
    Exit(Run(g, [&](MapService& s) { return s.CreateMap(o->name, o->tile_size_m, meta); },
             [](const json& m) {
               std::cout << "created map " << Str(m["name"]) << " (tile size "
                         << Str(m["tile_size_m"]) << " m)\n";
             }));
  });
}

void SetupVersions(CLI::App& app, Globals& g) {
  auto name = std::make_shared<std::string>();
  auto* cmd = app.add_subcommand("versions", "list the versions of a map");
  cmd->add_option("name", *name, "map")->required();
  AddJson(cmd, g);
  cmd->callback([name, &g] {
    Exit(Run(g, [&](MapService& s) { return s.ListVersions(*name); },
             [](const json& d) { VersionsTable(d["versions"], false); }));
  });
}

void SetupShow(CLI::App& app, Globals& g) {
  struct Opts {
    std::string name;
    std::optional<uint32_t> version;
  };
  auto o = std::make_shared<Opts>();
  auto* cmd = app.add_subcommand("show", "show one version (default: the head)");
  cmd->add_option("name", o->name, "map")->required();
  cmd->add_option("version", o->version, "version number");
  AddJson(cmd, g);
  cmd->callback([o, &g] {
    Exit(Run(g, [&](MapService& s) { return s.ShowVersion(o->name, o->version); },
             [](const json& v) {
               std::cout << "map        " << Str(v["map"]) << "\n"
                         << "version    " << v.value("version", 0) << " (parent "
                         << v.value("parent", 0) << ")"
                         << (v.value("rollback_of", 0) ? " rollback to " +
                                                             std::to_string(v.value("rollback_of", 0))
                                                       : std::string())
                         << "\n"
                         << "created    " << Str(v["created"]) << " by " << Str(v["author"]) << "\n"
                         << "message    " << Str(v["message"]) << "\n"
                         << "session    " << Str(v["session_id"]) << "  job " << v.value("job_id", 0)
                         << "\n"
                         << "points     " << v.value("points", 0) << " in " << v.value("tiles", 0)
                         << " tiles (" << v.value("tiles_changed", 0) << " changed)\n"
                         << "delta      +" << v.value("points_added", 0) << " -"
                         << v.value("points_removed", 0) << "  " << Changes(v["changes"]) << "\n"
                         << "tags       " << Tags(v) << "\n";
               if (v.contains("manifest")) {
                 std::cout << "stored     " << HumanBytes(v["manifest"].value("bytes", 0.0))
                           << " of tile blobs\n";
               }
               for (const auto& a : v.value("attachments", json::array())) {
                 std::cout << "attachment " << Str(a["name"]) << " (" << a.value("bytes", 0)
                           << " bytes)\n";
               }
             }));
  });
}

void SetupExport(CLI::App& app, Globals& g) {
  struct Opts {
    std::string name, out, format;
    std::optional<uint32_t> version;
    BoxOpt bbox;
    int grid_m = 20;
  };
  auto o = std::make_shared<Opts>();
  auto* cmd = app.add_subcommand("export", "write a version (or a region of it) to a file, an Autoware map or LAS");
  cmd->add_option("name", o->name, "map")->required();
  cmd->add_option("--version", o->version, "version (default: head)");
  cmd->add_option("--bbox", o->bbox.values, "x0 y0 x1 y1 (map frame, metres)")->expected(4);
  cmd->add_option("--out", o->out, "output file (.pcd .ply .bin .las), or a directory for --format autoware")->required();
  cmd->add_option("--format", o->format, "pcd, ply, las or autoware (default: by the --out extension)");
  // Autoware's own maps use 20 m tiles; its loader streams tiles within a radius of the vehicle.
  cmd->add_option("--grid", o->grid_m, "autoware: tile size in whole metres")->capture_default_str();
  AddJson(cmd, g);
  cmd->callback([o, &g] {
    ProgressBar bar(g, "export");
    Exit(Run(g, [&](MapService& s) { return ExportAs(s, o->name, o->version, o->bbox.Get(), o->out, o->format, o->grid_m, &bar); },
             [&](const json& d) {
               bar.Finish();
               std::cout << "wrote " << d.value("points", 0) << " points of " << Str(d["map"])
                         << " v" << d.value("version", 0) << " to " << Str(d["path"]);
               if (d.contains("tiles")) std::cout << " (" << d["tiles"].size() << " Autoware tiles)";
               std::cout << "\n";
             }));
  });
}

void SetupDiff(CLI::App& app, Globals& g) {
  struct Opts {
    std::string name, out_added, out_removed;
    uint32_t a = 0, b = 0;
  };
  auto o = std::make_shared<Opts>();
  auto* cmd = app.add_subcommand(
      "diff", "what changed from version A to B (tiles from manifests, points from delta logs)");
  cmd->add_option("name", o->name, "map")->required();
  cmd->add_option("a", o->a, "from version")->required();
  cmd->add_option("b", o->b, "to version")->required();
  cmd->add_option("--out-added", o->out_added, "write the added points here (.pcd/.ply)");
  cmd->add_option("--out-removed", o->out_removed, "write the removed points here (.pcd/.ply)");
  AddJson(cmd, g);
  cmd->callback([o, &g] {
    Exit(Run(g, [&](MapService& s) { return s.Diff(o->name, o->a, o->b, o->out_added, o->out_removed); },
             [](const json& d) {
               const json& t = d["tiles"];
               const json& p = d["points"];
               std::cout << Str(d["map"]) << " v" << d.value("a", 0) << " -> v" << d.value("b", 0)
                         << "\n"
                         << "tiles   added " << t.value("added", 0) << ", removed "
                         << t.value("removed", 0) << ", modified " << t.value("modified", 0)
                         << ", unchanged " << t.value("unchanged", 0) << "\n"
                         << "points  +" << p.value("added", 0) << " (" << Changes(p["added_by_class"])
                         << ")  -" << p.value("removed", 0) << " ("
                         << Changes(p["removed_by_class"]) << ")\n";
               if (d.contains("out_added")) std::cout << "added points   -> " << Str(d["out_added"]) << "\n";
               if (d.contains("out_removed")) std::cout << "removed points -> " << Str(d["out_removed"]) << "\n";
             }));
  });
}

void SetupHistory(CLI::App& app, Globals& g) {
  struct Opts {
    std::string name;
    BoxOpt bbox;
  };
  auto o = std::make_shared<Opts>();
  auto* cmd = app.add_subcommand("history", "versions that changed a region, with change counts");
  cmd->add_option("name", o->name, "map")->required();
  cmd->add_option("--bbox", o->bbox.values, "x0 y0 x1 y1 (map frame, metres)")->expected(4);
  AddJson(cmd, g);
  cmd->callback([o, &g] {
    Exit(Run(g, [&](MapService& s) { return s.History(o->name, o->bbox.Get()); },
             [](const json& d) { VersionsTable(d["versions"], true); }));
  });
}

void SetupRollback(CLI::App& app, Globals& g) {
  struct Opts {
    std::string name, message, author;
    uint32_t to = 0;
  };
  auto o = std::make_shared<Opts>();
  auto* cmd = app.add_subcommand("rollback", "commit a new version equal to an old one");
  cmd->add_option("name", o->name, "map")->required();
  cmd->add_option("--to", o->to, "version to restore")->required();
  cmd->add_option("--message", o->message, "why")->required();
  cmd->add_option("--author", o->author, "who (default: $USER)");
  AddJson(cmd, g);
  cmd->callback([o, &g] {
    if (o->author.empty()) {
      const char* user = std::getenv("USER");
      o->author = user ? user : "operator";
    }
    Exit(Run(g, [&](MapService& s) { return s.Rollback(o->name, o->to, o->message, o->author); },
             [](const json& v) {
               std::cout << "committed " << Str(v["map"]) << " v" << v.value("version", 0)
                         << " = v" << v.value("rollback_of", 0) << " (" << v.value("tiles_changed", 0)
                         << " tiles changed)\n";
             }));
  });
}

void SetupTag(CLI::App& app, Globals& g) {
  struct Opts {
    std::string name, label;
    uint32_t version = 0;
  };
  auto o = std::make_shared<Opts>();
  auto* cmd = app.add_subcommand("tag", "label a version");
  cmd->add_option("name", o->name, "map")->required();
  cmd->add_option("version", o->version, "version")->required();
  cmd->add_option("label", o->label, "label")->required();
  AddJson(cmd, g);
  cmd->callback([o, &g] {
    Exit(Run(g, [&](MapService& s) { return s.Tag(o->name, o->version, o->label); },
             [](const json& d) {
               std::cout << "tagged " << Str(d["map"]) << " v" << d.value("version", 0) << " as "
                         << Str(d["label"]) << "\n";
             }));
  });
}

const Registration kMaps("store-01-maps", SetupMaps);
const Registration kCreate("store-02-create-map", SetupCreateMap);
const Registration kVersions("store-03-versions", SetupVersions);
const Registration kShow("store-04-show", SetupShow);
const Registration kExport("store-05-export", SetupExport);
const Registration kDiff("store-06-diff", SetupDiff);
const Registration kHistory("store-07-history", SetupHistory);
const Registration kRollback("store-08-rollback", SetupRollback);
const Registration kTag("store-09-tag", SetupTag);

}  // namespace
}  // namespace mapkeep::cli
