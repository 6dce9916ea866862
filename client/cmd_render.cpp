// mapkeep render MAP --out X.png --color height|label|change|intensity: a bird's-eye view.
#include <memory>

#include "client/cli.h"
#include "client/map_source.h"
#include "core/common/cloud.h"
#include "core/io/cloud_io.h"
#include "core/render/bev_render.h"

namespace mapkeep::cli {
namespace {

struct RenderOpts {
  std::string map, out, color = "height", title;
  float resolution_m = 0.0f;
  int max_size_px = 1600;
};

int RunRender(const RenderOpts& o, const Globals& g) {
  render::ColorBy by = render::ColorBy::kHeight;
  if (o.color == "label") by = render::ColorBy::kLabel;
  else if (o.color == "change") by = render::ColorBy::kChange;
  else if (o.color == "intensity") by = render::ColorBy::kIntensity;
  else if (o.color != "height")
    return PrintError(g, Status::InvalidArgument("--color " + o.color + ": expected height, label, change or intensity"));
  auto cloud = io::ReadCloud(o.map);
  if (!cloud.ok()) return PrintError(g, cloud.status());
  if (by == render::ColorBy::kLabel && !cloud->has_label())
    return PrintError(g, Status::InvalidArgument(o.map + ": has no label field (try --color height)"));
  if (by == render::ColorBy::kChange && !cloud->has_change())
    return PrintError(g, Status::InvalidArgument(o.map + ": has no change field (write it with mapkeep process)"));
  if (by == render::ColorBy::kIntensity && !cloud->has_intensity())
    return PrintError(g, Status::InvalidArgument(o.map + ": has no intensity field"));
  render::BevOptions bo;
  bo.resolution_m = o.resolution_m;
  bo.max_size_px = o.max_size_px;
  bo.title = o.title.empty() ? o.map + " (" + o.color + ")" : o.title;
  if (by == render::ColorBy::kChange)
    for (int c = 1; c < kNumChangeClasses; ++c)
      bo.legend.emplace_back(ChangeClassName(static_cast<ChangeClass>(c)), render::ChangeColor(static_cast<uint8_t>(c)));
  const Status st = render::WriteBevPng(o.out, cloud->points, render::ColorPoints(*cloud, by), bo);
  if (!st.ok()) return PrintError(g, st);
  if (g.json) {
    PrintJson({{"out", o.out}, {"points", cloud->size()}, {"color", o.color}});
  } else {
    std::printf("%s: %zu points -> %s\n", o.map.c_str(), cloud->size(), o.out.c_str());
  }
  return 0;
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("render", "draw a bird's-eye view PNG of a map");
  auto o = std::make_shared<RenderOpts>();
  cmd->add_option("map", o->map, "map file (PCD/PLY/LAS/KITTI .bin) or store:NAME[@VERSION]")->required();
  cmd->add_option("--out", o->out, "PNG to write")->required();
  cmd->add_option("--color", o->color, "height | label | change | intensity (default height)");
  cmd->add_option("--resolution", o->resolution_m, "metres per pixel (default: fit --max-size)");
  cmd->add_option("--max-size", o->max_size_px, "longer image side in pixels when no --resolution");
  cmd->add_option("--title", o->title, "title drawn top-left");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] {
    auto r = *o;
    std::vector<MapSource> keep;  // a store:NAME[@VERSION] export lives until the command ends
    ResolveOrExit(g, &r.map, "MAP", &keep);
    Exit(RunRender(r, g));
  });
}

const Registration kReg("render", Setup);

}  // namespace
}  // namespace mapkeep::cli
