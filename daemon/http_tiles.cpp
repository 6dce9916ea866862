#include "daemon/http_tiles.h"

#include <algorithm>
#include <cmath>

#include "core/render/bev_render.h"

namespace mapkeep::daemon {
namespace {

// Overviews and diffs kept in memory (the versions on screen: a timeline click, a diff pair).
constexpr size_t kKeepOverviews = 4;
constexpr size_t kKeepDiffs = 2;
// Manifest tiles decoded per step while building an overview (bounds its peak memory).
constexpr size_t kOverviewBatchTiles = 64;

const render::Rgb kBackground = {250, 250, 250};
const render::Rgb kDiffBase = {200, 200, 200};
const render::Rgb kAddedColor = {30, 170, 60};
const render::Rgb kRemovedColor = {215, 30, 30};

std::string VersionKey(const std::string& map, uint32_t v) { return map + "@" + std::to_string(v); }

template <typename T>
std::shared_ptr<const T> Find(std::list<std::pair<std::string, std::shared_ptr<const T>>>& l, const std::string& key) {
  for (auto it = l.begin(); it != l.end(); ++it)
    if (it->first == key) {
      l.splice(l.begin(), l, it);  // most recently used first
      return l.front().second;
    }
  return nullptr;
}

template <typename T>
void Keep(std::list<std::pair<std::string, std::shared_ptr<const T>>>& l, const std::string& key,
          std::shared_ptr<const T> v, size_t max) {
  l.emplace_front(key, std::move(v));
  while (l.size() > max) l.pop_back();
}

// Points of `src` inside the tile's box (with a margin of `margin_m` for enlarged points).
void Clip(const std::vector<Eigen::Vector3f>& src, double x0, double y0, double side, double margin_m,
          std::vector<Eigen::Vector3f>* out, std::vector<size_t>* idx = nullptr) {
  for (size_t i = 0; i < src.size(); ++i) {
    const auto& p = src[i];
    if (p.x() < x0 - margin_m || p.y() < y0 - margin_m || p.x() >= x0 + side + margin_m ||
        p.y() >= y0 + side + margin_m)
      continue;
    out->push_back(p);
    if (idx) idx->push_back(i);
  }
}

}  // namespace

double TileSideM(int z) { return std::ldexp(1.0, 12 - z); }

bool ParseTileColor(const std::string& s, TileColor* out) {
  if (s == "change") *out = TileColor::kChange;
  else if (s == "height") *out = TileColor::kHeight;
  else return false;
  return true;
}

TileRenderer::TileRenderer(storage::MapStore* store, uint64_t cache_bytes) : store_(store), cache_bytes_(cache_bytes) {}

TileStats TileRenderer::stats() const {
  std::lock_guard lock(mu_);
  return stats_;
}

Result<std::shared_ptr<const TileRenderer::Overview>> TileRenderer::GetOverview(const std::string& map, uint32_t version) {
  const std::string key = VersionKey(map, version);
  {
    std::lock_guard lock(mu_);
    if (auto o = Find(overviews_, key)) return o;
  }
  std::lock_guard build(build_mu_);
  {
    std::lock_guard lock(mu_);  // built by another request while we waited
    if (auto o = Find(overviews_, key)) return o;
  }
  MAPKEEP_ASSIGN_OR_RETURN(auto manifest, store_->GetManifest(map, version));
  auto o = std::make_shared<Overview>();
  // cell -> index into o->points; the highest point of each cell wins (what a BEV shows).
  std::unordered_map<uint64_t, uint32_t> cells;
  bool first = true;
  Eigen::AlignedBox3f box;  // of every point, not only the cells' highest
  for (size_t begin = 0; begin < manifest.size(); begin += kOverviewBatchTiles) {
    std::vector<storage::TileKey> keys;
    for (size_t i = begin; i < std::min(manifest.size(), begin + kOverviewBatchTiles); ++i) keys.push_back(manifest[i].key);
    MAPKEEP_ASSIGN_OR_RETURN(auto tiles, store_->ReadTiles(map, version, keys));
    for (const auto& t : tiles) {
      const PointCloud& c = t.cloud;
      if (first && !c.empty()) o->has_change = c.has_change();
      for (size_t i = 0; i < c.size(); ++i) {
        const auto& p = c.points[i];
        if (!p.allFinite()) continue;
        box.extend(p);
        const auto cx = static_cast<int64_t>(std::floor(p.x() / kOverviewCellM));
        const auto cy = static_cast<int64_t>(std::floor(p.y() / kOverviewCellM));
        const uint64_t k = (static_cast<uint64_t>(cx) << 32) ^ static_cast<uint32_t>(cy);
        auto [it, inserted] = cells.try_emplace(k, static_cast<uint32_t>(o->points.size()));
        const uint8_t ch = c.has_change() ? c.change[i] : 0;
        if (inserted) {
          o->points.push_back(p);
          o->change.push_back(ch);
        } else if (p.z() > o->points[it->second].z()) {
          o->points[it->second] = p;
          o->change[it->second] = ch;
        }
      }
      if (!c.empty()) first = false;
    }
  }
  if (!o->points.empty()) {
    std::vector<float> z(o->points.size());
    for (size_t i = 0; i < z.size(); ++i) z[i] = o->points[i].z();
    const size_t lo = z.size() / 50, hi = z.size() - 1 - z.size() / 50;
    std::nth_element(z.begin(), z.begin() + lo, z.end());
    o->z_lo = z[lo];
    std::nth_element(z.begin(), z.begin() + hi, z.end());
    o->z_hi = std::max(z[hi], o->z_lo + 0.1f);
    o->extent = {box.min().x(), box.min().y(), box.max().x(), box.max().y()};
    std::vector<float> xs(o->points.size()), ys(o->points.size());
    for (size_t i = 0; i < xs.size(); ++i) {
      xs[i] = o->points[i].x();
      ys[i] = o->points[i].y();
    }
    const size_t p1 = xs.size() / 100, p99 = xs.size() - 1 - xs.size() / 100;
    auto at = [](std::vector<float>& v, size_t k) {
      std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
      return static_cast<double>(v[k]);
    };
    o->view = {at(xs, p1), at(ys, p1), at(xs, p99), at(ys, p99)};
  }
  std::lock_guard lock(mu_);
  ++stats_.overviews;
  Keep<Overview>(overviews_, key, o, kKeepOverviews);
  return std::shared_ptr<const Overview>(o);
}

Result<std::shared_ptr<const TileRenderer::DiffPoints>> TileRenderer::GetDiff(const std::string& map, uint32_t a, uint32_t b) {
  const std::string key = VersionKey(map, a) + ">" + std::to_string(b);
  {
    std::lock_guard lock(mu_);
    if (auto d = Find(diffs_, key)) return d;
  }
  std::lock_guard build(build_mu_);
  {
    std::lock_guard lock(mu_);
    if (auto d = Find(diffs_, key)) return d;
  }
  MAPKEEP_ASSIGN_OR_RETURN(storage::DiffResult diff, store_->Diff(map, a, b, /*want_points=*/true));
  auto d = std::make_shared<DiffPoints>();
  // Diff(a, b) is the change from a to b whatever the order of the arguments.
  d->added = std::move(diff.added.points);
  d->removed = std::move(diff.removed.points);
  std::lock_guard lock(mu_);
  Keep<DiffPoints>(diffs_, key, d, kKeepDiffs);
  return std::shared_ptr<const DiffPoints>(d);
}

Result<std::array<double, 4>> TileRenderer::Extent(const std::string& map, uint32_t version) {
  MAPKEEP_ASSIGN_OR_RETURN(auto o, GetOverview(map, version));
  return o->extent;
}

Result<std::array<double, 4>> TileRenderer::ViewBox(const std::string& map, uint32_t version) {
  MAPKEEP_ASSIGN_OR_RETURN(auto o, GetOverview(map, version));
  return o->view;
}

Result<std::vector<uint8_t>> TileRenderer::Render(const TileRequest& r) {
  const double side = TileSideM(r.z);
  const double res = side / kTilePx;
  const double x0 = static_cast<double>(r.x) * side, y0 = static_cast<double>(r.y) * side;
  // The overview fixes the height ramp (and serves coarse tiles).
  const uint32_t base_version = r.diff_from ? r.diff_from : r.version;
  MAPKEEP_ASSIGN_OR_RETURN(auto overview, GetOverview(r.map, base_version));
  std::vector<Eigen::Vector3f> pts;
  std::vector<uint8_t> change;
  const bool coarse = res >= kOverviewCellM;
  // Points are drawn as squares of at least one overview cell / the typical point spacing.
  const int point_px = std::clamp(static_cast<int>(std::ceil((coarse ? kOverviewCellM : 0.1) / res)), 1, 8);
  if (coarse) {
    std::vector<size_t> idx;
    Clip(overview->points, x0, y0, side, 0.0, &pts, &idx);
    for (size_t i : idx) change.push_back(overview->change[i]);
  } else {
    storage::BBox2d box{x0, y0, x0 + side, y0 + side};
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud c, store_->ReadVersion(r.map, base_version, box));
    pts = std::move(c.points);
    change = c.has_change() ? std::move(c.change) : std::vector<uint8_t>(pts.size(), 0);
  }
  render::BevOptions opt;
  opt.background = kBackground;
  opt.resolution_m = static_cast<float>(res);
  opt.point_size_px = point_px;
  opt.x0 = static_cast<float>(x0);
  opt.y0 = static_cast<float>(y0);
  // x1 - x0 = (kTilePx - 1) pixels: MakeCanvas adds one, so the image is kTilePx wide.
  opt.x1 = static_cast<float>(x0 + side - res);
  opt.y1 = static_cast<float>(y0 + side - res);
  std::vector<render::Rgb> colors(pts.size());
  for (size_t i = 0; i < pts.size(); ++i) {
    if (r.diff_from) colors[i] = kDiffBase;
    else if (r.color == TileColor::kHeight)
      colors[i] = render::Ramp((pts[i].z() - overview->z_lo) / (overview->z_hi - overview->z_lo));
    else colors[i] = overview->has_change ? render::ChangeColor(change[i]) : render::Rgb{90, 90, 90};
  }
  std::vector<render::BevLayer> layers;
  layers.push_back({&pts, {}, &colors});
  std::vector<Eigen::Vector3f> added, removed;
  if (r.diff_from) {
    MAPKEEP_ASSIGN_OR_RETURN(auto diff, GetDiff(r.map, r.diff_from, r.version));
    Clip(diff->removed, x0, y0, side, res * 2, &removed);
    Clip(diff->added, x0, y0, side, res * 2, &added);
    layers.push_back({&removed, kRemovedColor, nullptr});
    layers.push_back({&added, kAddedColor, nullptr});
    // Change is what the operator looks for: never thinner than 2 px.
    opt.point_size_px = std::max(2, point_px);
  }
  return render::EncodeBevOverlayPng(layers, opt);
}

Result<std::shared_ptr<const std::vector<uint8_t>>> TileRenderer::Tile(const TileRequest& r) {
  if (r.z < 0 || r.z > kMaxTileLevel)
    return Status::InvalidArgument("tile level " + std::to_string(r.z) + " is outside 0.." + std::to_string(kMaxTileLevel));
  if (r.version == 0) return Status::InvalidArgument("tile: version must be resolved (>= 1)");
  const std::string key = VersionKey(r.map, r.version) + "/" + std::to_string(r.diff_from) + "/" +
                          std::to_string(static_cast<int>(r.color)) + "/" + std::to_string(r.z) + "/" +
                          std::to_string(r.x) + "/" + std::to_string(r.y);
  {
    std::lock_guard lock(mu_);
    auto it = tiles_.find(key);
    if (it != tiles_.end()) {
      lru_.splice(lru_.begin(), lru_, it->second.second);
      ++stats_.cache_hits;
      return it->second.first;
    }
  }
  MAPKEEP_ASSIGN_OR_RETURN(auto png, Render(r));
  auto shared = std::make_shared<const std::vector<uint8_t>>(std::move(png));
  std::lock_guard lock(mu_);
  ++stats_.rendered;
  if (tiles_.count(key)) return shared;  // rendered twice concurrently: keep the first
  lru_.push_front(key);
  tiles_.emplace(key, std::make_pair(shared, lru_.begin()));
  tile_bytes_ += shared->size();
  while (tile_bytes_ > cache_bytes_ && !lru_.empty()) {
    auto it = tiles_.find(lru_.back());
    tile_bytes_ -= it->second.first->size();
    tiles_.erase(it);
    lru_.pop_back();
  }
  return shared;
}

}  // namespace mapkeep::daemon
