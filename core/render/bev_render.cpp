#include "core/render/bev_render.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/common/semantic.h"

namespace mapkeep::render {

Rgb Ramp(float t) {
  t = std::clamp(t, 0.0f, 1.0f);
  // Piecewise-linear blue -> cyan -> green -> yellow -> red.
  const float stops[5][3] = {{48, 18, 200}, {30, 190, 230}, {60, 200, 60}, {250, 220, 40}, {210, 30, 30}};
  const float x = t * 4.0f;
  const int i = std::min(3, static_cast<int>(x));
  const float f = x - static_cast<float>(i);
  Rgb c{};
  for (int k = 0; k < 3; ++k)
    c[k] = static_cast<uint8_t>(stops[i][k] + f * (stops[i + 1][k] - stops[i][k]));
  return c;
}

Rgb LabelColor(uint16_t label) {
  using namespace semantic;
  switch (StaticCounterpart(label)) {
    case kCar: return {100, 150, 245};
    case kBicycle: return {100, 230, 245};
    case kBus: case kTruck: case kOtherVehicle: case kOnRails: return {80, 30, 180};
    case kMotorcycle: return {30, 60, 150};
    case kPerson: return {255, 30, 30};
    case kBicyclist: case kMotorcyclist: return {255, 40, 200};
    case kRoad: return {255, 0, 255};
    case kParking: return {255, 150, 255};
    case kSidewalk: return {75, 0, 75};
    case kOtherGround: return {175, 0, 75};
    case kBuilding: return {255, 200, 0};
    case kFence: return {255, 120, 50};
    case kOtherStructure: return {255, 150, 0};
    case kLaneMarking: return {150, 255, 170};
    case kVegetation: return {0, 175, 0};
    case kTrunk: return {135, 60, 0};
    case kTerrain: return {150, 240, 80};
    case kPole: return {255, 240, 150};
    case kTrafficSign: return {255, 0, 0};
    case kOtherObject: return {50, 255, 255};
    default: return {120, 120, 120};
  }
}

Rgb ChangeColor(uint8_t change_class) {
  switch (static_cast<ChangeClass>(change_class)) {
    case ChangeClass::kPreviouslyExplored: return {150, 150, 150};
    case ChangeClass::kNewlyExplored: return {60, 120, 230};
    case ChangeClass::kCoExisting: return {90, 90, 90};
    case ChangeClass::kObsolete: return {220, 30, 30};
    case ChangeClass::kEmerging: return {30, 190, 60};
    default: return {200, 200, 200};
  }
}

std::vector<Rgb> ColorPoints(const PointCloud& cloud, ColorBy by) {
  std::vector<Rgb> colors(cloud.size(), Rgb{80, 80, 80});
  if (cloud.empty()) return colors;
  auto ramp_by = [&](auto value_of) {
    std::vector<float> v(cloud.size());
    for (size_t i = 0; i < cloud.size(); ++i) v[i] = value_of(i);
    std::vector<float> s = v;
    const size_t lo = s.size() / 50, hi = s.size() - 1 - s.size() / 50;
    std::nth_element(s.begin(), s.begin() + lo, s.end());
    const float vmin = s[lo];
    std::nth_element(s.begin(), s.begin() + hi, s.end());
    const float vmax = s[hi];
    const float span = std::max(1e-6f, vmax - vmin);
    for (size_t i = 0; i < cloud.size(); ++i) colors[i] = Ramp((v[i] - vmin) / span);
  };
  switch (by) {
    case ColorBy::kHeight:
      ramp_by([&](size_t i) { return cloud.points[i].z(); });
      break;
    case ColorBy::kIntensity:
      if (cloud.has_intensity()) ramp_by([&](size_t i) { return cloud.intensity[i]; });
      break;
    case ColorBy::kLabel:
      if (cloud.has_label())
        for (size_t i = 0; i < cloud.size(); ++i) colors[i] = LabelColor(cloud.label[i]);
      break;
    case ColorBy::kChange:
      if (cloud.has_change())
        for (size_t i = 0; i < cloud.size(); ++i) colors[i] = ChangeColor(cloud.change[i]);
      break;
  }
  return colors;
}

namespace {

struct Canvas {
  cv::Mat image;
  float x0, y0, res;
};

Result<Canvas> MakeCanvas(const std::vector<const std::vector<Eigen::Vector3f>*>& sets,
                          const BevOptions& o) {
  float x0 = o.x0, y0 = o.y0, x1 = o.x1, y1 = o.y1;
  if (!(x1 > x0 && y1 > y0)) {
    Eigen::AlignedBox3f box;
    for (const auto* s : sets)
      for (const auto& p : *s)
        if (p.allFinite()) box.extend(p);
    if (box.isEmpty()) return Status::InvalidArgument("nothing to render: no finite points");
    x0 = box.min().x(); y0 = box.min().y(); x1 = box.max().x(); y1 = box.max().y();
  }
  const float span = std::max({x1 - x0, y1 - y0, 1e-3f});
  float res = o.resolution_m > 0 ? o.resolution_m : span / static_cast<float>(std::max(16, o.max_size_px));
  const int w = std::clamp(static_cast<int>(std::ceil((x1 - x0) / res)) + 1, 1, 16000);
  const int h = std::clamp(static_cast<int>(std::ceil((y1 - y0) / res)) + 1, 1, 16000);
  Canvas c{cv::Mat(h, w, CV_8UC3, cv::Scalar(o.background[2], o.background[1], o.background[0])),
           x0, y0, res};
  return c;
}

void Annotate(cv::Mat& img, const BevOptions& o) {
  int y = 22;
  if (!o.title.empty()) {
    cv::putText(img, o.title, {8, y}, cv::FONT_HERSHEY_SIMPLEX, 0.6, {0, 0, 0}, 2);
    y += 24;
  }
  for (const auto& [name, c] : o.legend) {
    cv::rectangle(img, {8, y - 12}, {22, y + 2}, cv::Scalar(c[2], c[1], c[0]), cv::FILLED);
    cv::putText(img, name, {28, y}, cv::FONT_HERSHEY_SIMPLEX, 0.5, {0, 0, 0}, 1);
    y += 20;
  }
}

Status Write(const std::string& path, const cv::Mat& img) {
  try {
    if (!cv::imwrite(path, img)) return Status::IoError(path + ": could not write PNG");
  } catch (const cv::Exception& e) {
    return Status::IoError(path + ": " + e.what());
  }
  return Status::Ok();
}

}  // namespace

namespace {

void Plot(Canvas& c, const Eigen::Vector3f& p, const Rgb& color, int size_px) {
  if (!p.allFinite()) return;
  const int u = static_cast<int>(std::floor((p.x() - c.x0) / c.res));
  const int v = c.image.rows - 1 - static_cast<int>(std::floor((p.y() - c.y0) / c.res));
  const cv::Vec3b bgr(color[2], color[1], color[0]);
  if (size_px <= 1) {
    if (u < 0 || v < 0 || u >= c.image.cols || v >= c.image.rows) return;
    c.image.at<cv::Vec3b>(v, u) = bgr;
    return;
  }
  const int h = size_px / 2;
  for (int dv = -h; dv < size_px - h; ++dv)
    for (int du = -h; du < size_px - h; ++du) {
      const int uu = u + du, vv = v + dv;
      if (uu < 0 || vv < 0 || uu >= c.image.cols || vv >= c.image.rows) continue;
      c.image.at<cv::Vec3b>(vv, uu) = bgr;
    }
}

Result<cv::Mat> Render(const std::vector<Eigen::Vector3f>& points, const std::vector<Rgb>& colors,
                       const BevOptions& options) {
  if (colors.size() != points.size())
    return Status::InvalidArgument("BEV render: colors and points differ in size");
  auto canvas = MakeCanvas({&points}, options);
  if (!canvas.ok()) return canvas.status();
  Canvas& c = *canvas;
  std::vector<uint32_t> order(points.size());
  std::iota(order.begin(), order.end(), 0u);
  std::sort(order.begin(), order.end(), [&](uint32_t a, uint32_t b) { return points[a].z() < points[b].z(); });
  for (uint32_t i : order) Plot(c, points[i], colors[i], options.point_size_px);
  Annotate(c.image, options);
  return c.image;
}

Result<cv::Mat> RenderOverlay(const std::vector<BevLayer>& layers, const BevOptions& options) {
  std::vector<const std::vector<Eigen::Vector3f>*> sets;
  for (const auto& l : layers) {
    if (!l.points) continue;
    if (l.colors && l.colors->size() != l.points->size())
      return Status::InvalidArgument("BEV overlay: a layer's colors and points differ in size");
    sets.push_back(l.points);
  }
  auto canvas = MakeCanvas(sets, options);
  if (!canvas.ok()) return canvas.status();
  Canvas& c = *canvas;
  for (const auto& l : layers) {
    if (!l.points) continue;
    for (size_t i = 0; i < l.points->size(); ++i)
      Plot(c, (*l.points)[i], l.colors ? (*l.colors)[i] : l.color, options.point_size_px);
  }
  Annotate(c.image, options);
  return c.image;
}

Result<std::vector<uint8_t>> Encode(const cv::Mat& img) {
  std::vector<uint8_t> bytes;
  try {
    if (!cv::imencode(".png", img, bytes)) return Status::Internal("PNG encoding failed");
  } catch (const cv::Exception& e) {
    return Status::Internal(std::string("PNG encoding failed: ") + e.what());
  }
  return bytes;
}

}  // namespace

Status WriteBevPng(const std::string& path, const std::vector<Eigen::Vector3f>& points,
                   const std::vector<Rgb>& colors, const BevOptions& options) {
  MAPKEEP_ASSIGN_OR_RETURN(cv::Mat img, Render(points, colors, options));
  return Write(path, img);
}

Result<std::vector<uint8_t>> EncodeBevPng(const std::vector<Eigen::Vector3f>& points,
                                          const std::vector<Rgb>& colors, const BevOptions& options) {
  MAPKEEP_ASSIGN_OR_RETURN(cv::Mat img, Render(points, colors, options));
  return Encode(img);
}

Status WriteBevOverlayPng(const std::string& path, const std::vector<BevLayer>& layers,
                          const BevOptions& options) {
  MAPKEEP_ASSIGN_OR_RETURN(cv::Mat img, RenderOverlay(layers, options));
  return Write(path, img);
}

Result<std::vector<uint8_t>> EncodeBevOverlayPng(const std::vector<BevLayer>& layers,
                                                 const BevOptions& options) {
  MAPKEEP_ASSIGN_OR_RETURN(cv::Mat img, RenderOverlay(layers, options));
  return Encode(img);
}

}  // namespace mapkeep::render
