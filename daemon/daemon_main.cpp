#include "daemon/daemon_main.h"

#include <pthread.h>
#include <signal.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>

#include "daemon/backend_factory.h"
#include "daemon/config.h"
#include "daemon/server.h"
#ifdef MAPKEEP_DAEMON_HAVE_HTTP
#include "daemon/http_server.h"
#endif

namespace mapkeep::daemon {

int DaemonMain(int argc, char** argv, const RunnerOverride& runner_override) {
  std::string config_path;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if ((a == "--config" || a == "-c") && i + 1 < argc) {
      config_path = argv[++i];
    } else if (a == "--help" || a == "-h") {
      std::printf(
          "usage: mapkeepd --config FILE\n  FILE: JSON config (see deploy/mapkeepd.json)\n");
      return 0;
    } else {
      std::fprintf(stderr, "mapkeepd: unknown argument '%s' (usage: mapkeepd --config FILE)\n",
                   a.c_str());
      return 2;
    }
  }
  if (config_path.empty()) {
    std::fprintf(stderr, "mapkeepd: --config FILE is required\n");
    return 2;
  }
  auto config = LoadConfig(config_path);
  if (!config.ok()) {
    std::fprintf(stderr, "mapkeepd: %s\n", config.status().ToString().c_str());
    return 2;
  }
  auto log = MakeLogger(*config);
  // SIGTERM/SIGINT are taken synchronously by sigwait below: block them before any thread starts.
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, SIGTERM);
  sigaddset(&set, SIGINT);
  pthread_sigmask(SIG_BLOCK, &set, nullptr);
  signal(SIGPIPE, SIG_IGN);

  std::error_code ec;
  std::filesystem::create_directories(config->store, ec);
  auto backend = OpenBackend(*config, log);
  if (!backend.ok()) {
    log->critical("cannot open the store {}: {}", config->store, backend.status().ToString());
    return 1;
  }
  std::optional<mapkeep::Result<JobRunner>> overridden;
  if (runner_override) overridden = runner_override(config->pipeline, backend->get());
  auto runner =
      overridden ? std::move(*overridden) : MakeJobRunner(config->pipeline, backend->get());
  if (!runner.ok()) {
    log->critical("{}", runner.status().ToString());
    return 2;
  }
  auto server = Server::Start(*config, backend->get(), *runner, log);
  if (!server.ok()) {
    log->critical("cannot start: {}", server.status().ToString());
    return 1;
  }
  std::string http_url;
#ifdef MAPKEEP_DAEMON_HAVE_HTTP
  std::unique_ptr<HttpServer> http;
  if (!config->http.listen.empty()) {
    auto h = HttpServer::Start(*config, backend->get(), StoreOf(backend->get()), log);
    if (!h.ok()) {
      log->critical("cannot start the web page: {}", h.status().ToString());
      (*server)->Stop();
      return 1;
    }
    http = std::move(*h);
    http_url = http->url();
  }
#else
  if (!config->http.listen.empty())
    log->warn("http.listen is set but this mapkeepd was built without cpp-httplib: no web page");
#endif
  // Machine-readable line for scripts and tests that start mapkeepd on port 0.
  std::printf("mapkeepd ready frontend=%s events=%s%s%s\n", (*server)->frontend_endpoint().c_str(),
              (*server)->events_endpoint().c_str(),
              http_url.empty() ? "" : " http=", http_url.c_str());
  std::fflush(stdout);
  int sig = 0;
  sigwait(&set, &sig);
  log->info("signal {} received: shutting down (running jobs are re-queued at their next stage)",
            sig);
#ifdef MAPKEEP_DAEMON_HAVE_HTTP
  if (http) http->Stop();
#endif
  (*server)->Stop();
  server->reset();
  return 0;
}

}  // namespace mapkeep::daemon
