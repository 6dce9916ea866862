// mapkeep demo [--keep DIR]: the whole system on a simulated site, one step after the other.
// For now: simulate a 3-epoch block site and summarise it. Later stages (upload, align,
// persistence, change, versions) add a step function each to kSteps.

#include <filesystem>
#include <functional>
#include <iostream>
#include <memory>
#include <random>

#include "client/cli.h"
#include "client/cmd_simulate.h"

namespace mapkeep::cli {
namespace {

struct DemoOptions {
  std::string keep;  // keep everything in this directory (else a temporary one, removed)
};

/// What the steps share.
struct DemoContext {
  const Globals* g = nullptr;
  std::string dir;             // working directory of the demo
  std::string sessions_dir;    // dir/sites/block: epoch_00, epoch_01, ...
  SimulateSummary site;        // filled by StepSimulate
  nlohmann::json report = nlohmann::json::object();  // --json: one entry per step
};

using StepFn = std::function<Status(DemoContext&)>;
struct Step {
  const char* name;
  StepFn fn;
};

// ---- step 1: a simulated block site, three epochs months apart ----
Status StepSimulate(DemoContext& ctx) {
  SimulateOptions o;
  o.preset = "block";
  o.seed = 42;
  o.epochs = 3;
  o.scans = 30;
  o.surface_spacing_m = 0.2;
  o.out = ctx.sessions_dir;
  Globals quiet = *ctx.g;
  quiet.json = true;  // no progress bar inside; the demo prints its own summary
  MAPKEEP_ASSIGN_OR_RETURN(ctx.site, SimulateSite(o, quiet));
  if (ctx.g->json) {
    ctx.report["simulate"] = SimulateSummaryJson(ctx.site);
  } else {
    PrintSimulateSummary(ctx.site, *ctx.g);
  }
  return Status::Ok();
}

const Step kSteps[] = {
    {"simulate a 3-epoch block site", StepSimulate},
};

std::string MakeTempDir() {
  std::error_code ec;
  const auto base = std::filesystem::temp_directory_path(ec);
  std::random_device rd;
  for (int i = 0; i < 100; ++i) {
    const auto p = base / ("mapkeep-demo-" + std::to_string(rd()));
    if (std::filesystem::create_directory(p, ec)) return p.string();
  }
  return "";
}

int RunDemo(const DemoOptions& o, const Globals& g) {
  DemoContext ctx;
  ctx.g = &g;
  const bool temporary = o.keep.empty();
  ctx.dir = temporary ? MakeTempDir() : o.keep;
  if (ctx.dir.empty()) return PrintError(g, Status::IoError("cannot create a temporary directory"));
  std::error_code ec;
  std::filesystem::create_directories(ctx.dir, ec);
  ctx.sessions_dir = (std::filesystem::path(ctx.dir) / "sites" / "block").string();
  int code = 0;
  int n = 0;
  for (const Step& step : kSteps) {
    ++n;
    if (!g.json)
      std::cout << "== step " << n << "/" << std::size(kSteps) << ": " << step.name << " ==\n";
    const Status st = step.fn(ctx);
    if (!st.ok()) {
      code = PrintError(g, st.WithContext(step.name));
      break;
    }
    if (!g.json) std::cout << "\n";
  }
  if (g.json) {
    ctx.report["dir"] = ctx.dir;
    ctx.report["kept"] = !temporary;
    ctx.report["ok"] = code == 0;
    PrintJson(ctx.report);
  } else if (!temporary) {
    std::cout << "demo files kept in " << ctx.dir << "\n";
  }
  if (temporary) std::filesystem::remove_all(ctx.dir, ec);
  return code;
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("demo", "run the demo on a simulated site (temporary directory)");
  auto o = std::make_shared<DemoOptions>();
  cmd->add_option("--keep", o->keep, "keep the demo's files in DIR");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] { Exit(RunDemo(*o, g)); });
}

const Registration kReg("demo", Setup);

}  // namespace
}  // namespace mapkeep::cli
