#pragma once
// Bird's-eye-view PNG renders of point clouds, for people who would rather look than read.

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"

namespace mapkeep::render {

using Rgb = std::array<uint8_t, 3>;

struct BevOptions {
  float resolution_m = 0.0f;       // metres per pixel; 0 = fit max_size_px
  int max_size_px = 1600;          // longer side when resolution_m == 0
  Rgb background = {255, 255, 255};
  // Optional fixed extent (x0, y0, x1, y1); used when x1 > x0 and y1 > y0.
  float x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  // Side of the square drawn per point, pixels: > 1 when the view is zoomed in past the point
  // spacing (the web page's tiles), so surfaces stay closed instead of dotted.
  int point_size_px = 1;
  std::string title;               // drawn top-left when non-empty
  std::vector<std::pair<std::string, Rgb>> legend;  // drawn below the title
};

enum class ColorBy { kHeight, kLabel, kChange, kIntensity };

/// Colour per point: height (turbo-like ramp over the 2nd..98th percentile of z), SemanticKITTI
/// label (its standard palette), change class, or intensity.
std::vector<Rgb> ColorPoints(const PointCloud& cloud, ColorBy by);
/// Ramp for t in [0,1] (blue -> green -> yellow -> red).
Rgb Ramp(float t);
Rgb LabelColor(uint16_t label);
Rgb ChangeColor(uint8_t change_class);

/// Renders points (higher z drawn last) and writes a PNG. colors.size() must equal points.
Status WriteBevPng(const std::string& path, const std::vector<Eigen::Vector3f>& points,
                   const std::vector<Rgb>& colors, const BevOptions& options = {});

/// As WriteBevPng, but returns the PNG bytes (the web page's tiles, daemon/http_tiles.cpp).
Result<std::vector<uint8_t>> EncodeBevPng(const std::vector<Eigen::Vector3f>& points,
                                          const std::vector<Rgb>& colors,
                                          const BevOptions& options = {});

/// Overlay of several layers (each its own colour), drawn in order.
struct BevLayer {
  const std::vector<Eigen::Vector3f>* points = nullptr;
  Rgb color{};
  const std::vector<Rgb>* colors = nullptr;  // per point (same size as points) when set
};
Status WriteBevOverlayPng(const std::string& path, const std::vector<BevLayer>& layers,
                          const BevOptions& options = {});
/// As WriteBevOverlayPng, but returns the PNG bytes. A layer with `colors` set uses them
/// per point instead of `color`.
Result<std::vector<uint8_t>> EncodeBevOverlayPng(const std::vector<BevLayer>& layers,
                                                 const BevOptions& options = {});

}  // namespace mapkeep::render
