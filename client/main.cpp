// mapkeep: the command-line client. Offline commands work on files or a local store
// (--store DIR); remote commands talk to mapkeepd (--server tcp://HOST:PORT).

#include <iostream>

#include "core/common/allocator.h"
#include "client/cli.h"

namespace mapkeep::cli {
void SetupAllCommands(CLI::App& app, Globals& g);
}

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  CLI::App app{
      "mapkeep - lifelong LiDAR map server and tools.\n"
      "Aligns robot sessions to a site's map, removes what is not permanent, detects real\n"
      "structural change and keeps a versioned map with delta logs."};
  app.set_version_flag("--version", "mapkeep 0.1.0");
  app.require_subcommand(1);
  mapkeep::cli::Globals globals;
  app.add_option("--store", globals.store, "local map store directory")->envname("MAPKEEP_STORE");
  app.add_option("--postgres", globals.postgres,
                 "libpq conninfo of a multi-node store's metadata (then --store is its shared blob directory)")
      ->envname("MAPKEEP_POSTGRES");
  app.add_option("--server", globals.server, "mapkeepd endpoint, e.g. tcp://127.0.0.1:7600")
      ->envname("MAPKEEP_SERVER");
  app.add_option("--key", globals.key_file, "client key pair file (CURVE)")->envname("MAPKEEP_KEY");
  app.add_option("--server-key", globals.server_key, "server public key file (CURVE)")
      ->envname("MAPKEEP_SERVER_KEY");
  app.add_flag("-q,--quiet", globals.quiet, "no progress bars");
  app.fallthrough();
  mapkeep::cli::SetupAllCommands(app, globals);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    std::cerr << "mapkeep: error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
