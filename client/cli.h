#pragma once
// The mapkeep CLI's plumbing: command registration, global options, output helpers.
//
// Each command lives in its own client/cmd_<name>.cpp and registers itself:
//
//   namespace {
//   void Setup(CLI::App& app, mapkeep::cli::Globals& g) {
//     auto* cmd = app.add_subcommand("info", "print what a file or session holds");
//     auto opts = std::make_shared<Opts>();
//     cmd->add_option("path", opts->path)->required();
//     cmd->callback([opts, &g] { mapkeep::cli::Exit(RunInfo(*opts, g)); });
//   }
//   const mapkeep::cli::Registration kReg("info", Setup);
//   }
//
// A command reports its exit code with cli::Exit(code) (0 = success); errors are printed with
// cli::PrintError (stderr, or {"error": {...}} on stdout with --json).

#include <functional>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "core/common/status.h"

namespace mapkeep::cli {

struct Globals {
  std::string store;        // --store DIR (local store commands)
  std::string postgres;     // --postgres CONNINFO: the store's metadata is in PostgreSQL (several
                            // mapkeepd nodes); --store is then the shared blob directory
  std::string server;       // --server tcp://HOST:PORT (remote commands)
  std::string key_file;     // --key FILE (client CURVE key pair)
  std::string server_key;   // --server-key FILE (server public key)
  bool json = false;        // --json: machine-readable output on stdout
  bool quiet = false;       // -q: no progress bars
};

using SetupFn = std::function<void(CLI::App&, Globals&)>;

/// Registers a command's setup function at static-initialisation time. Order of `sort_key`
/// decides the order in --help.
struct Registration {
  Registration(const char* sort_key, SetupFn fn);
};

/// Ends the command with `code` (thrown through CLI11 and returned from main).
[[noreturn]] void Exit(int code);

/// Prints a failed Status (human: "mapkeep: error: ..." on stderr; json: {"error": ...}) and
/// returns the exit code for it (2 for invalid input, 1 otherwise).
int PrintError(const Globals& g, const Status& status);
/// Prints a JSON document on stdout (pretty, 2 spaces).
void PrintJson(const nlohmann::json& j);

/// A simple aligned table for human output.
class Table {
 public:
  explicit Table(std::vector<std::string> header) : header_(std::move(header)) {}
  void Row(std::vector<std::string> cells) { rows_.push_back(std::move(cells)); }
  std::string ToString() const;
  void Print() const;

 private:
  std::vector<std::string> header_;
  std::vector<std::vector<std::string>> rows_;
};

/// Progress bar on stderr, drawn only when stderr is a terminal and not quiet/json.
class ProgressBar {
 public:
  ProgressBar(const Globals& g, std::string label);
  ~ProgressBar();
  /// fraction in [0,1]; stage is shown beside the bar.
  void Update(double fraction, const std::string& stage = "");
  void Finish();

 private:
  bool enabled_ = false;
  bool finished_ = false;
  std::string label_;
  int last_permille_ = -1;
  std::string last_stage_;
};

/// "1.23 M", "456 k" for counts; "12.3 MB" for bytes.
std::string HumanCount(double n);
std::string HumanBytes(double bytes);

}  // namespace mapkeep::cli
