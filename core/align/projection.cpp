#include "core/align/projection.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include <opencv2/imgproc.hpp>

namespace mapkeep::align {

ProjectionGrid ProjectionGrid::Covering(const Eigen::AlignedBox3d& box, double resolution_m,
                                        ProjectionView view) {
  ProjectionGrid g;
  g.view = view;
  g.resolution_m = resolution_m;
  const Eigen::Vector3d lo = g.ToUvw(box.min());
  const Eigen::Vector3d hi = g.ToUvw(box.max());
  g.origin_u_m = lo.x();
  g.origin_v_m = lo.y();
  g.depth_min_m = lo.z();
  g.depth_max_m = hi.z();
  g.width_px = std::max(1, static_cast<int>(std::ceil((hi.x() - lo.x()) / resolution_m)));
  g.height_px = std::max(1, static_cast<int>(std::ceil((hi.y() - lo.y()) / resolution_m)));
  // A box face exactly on a pixel edge would leave the far-face points out: extend by one.
  if (g.origin_u_m + g.width_px * resolution_m <= hi.x()) ++g.width_px;
  if (g.origin_v_m + g.height_px * resolution_m <= hi.y()) ++g.height_px;
  return g;
}

Eigen::Vector3d ProjectionGrid::ToUvw(const Eigen::Vector3d& p) const {
  return view == ProjectionView::kBev ? Eigen::Vector3d(p.x(), p.y(), p.z())
                                      : Eigen::Vector3d(p.x(), p.z(), p.y());
}

Eigen::Vector3d ProjectionGrid::FromUvw(const Eigen::Vector3d& uvw) const {
  return view == ProjectionView::kBev ? Eigen::Vector3d(uvw.x(), uvw.y(), uvw.z())
                                      : Eigen::Vector3d(uvw.x(), uvw.z(), uvw.y());
}

bool ProjectionGrid::ToPixel(const Eigen::Vector3d& p, int* col, int* row) const {
  const Eigen::Vector3d uvw = ToUvw(p);
  if (!(uvw.z() >= depth_min_m && uvw.z() <= depth_max_m)) return false;
  const double fu = std::floor((uvw.x() - origin_u_m) / resolution_m);
  const double fv = std::floor((uvw.y() - origin_v_m) / resolution_m);
  if (!(fu >= 0 && fv >= 0 && fu < width_px && fv < height_px)) return false;
  *col = static_cast<int>(fu);
  *row = height_px - 1 - static_cast<int>(fv);
  return true;
}

Eigen::Vector2d ProjectionGrid::ToImage(const Eigen::Vector2d& uv) const {
  return {(uv.x() - origin_u_m) / resolution_m - 0.5,
          height_px - 0.5 - (uv.y() - origin_v_m) / resolution_m};
}

Eigen::Vector2d ProjectionGrid::FromImage(const Eigen::Vector2d& xy) const {
  return {origin_u_m + (xy.x() + 0.5) * resolution_m,
          origin_v_m + (height_px - 0.5 - xy.y()) * resolution_m};
}

Eigen::AlignedBox3d ProjectionGrid::CellBounds(int col, int row) const {
  const double u0 = origin_u_m + col * resolution_m;
  const double v0 = origin_v_m + (height_px - 1 - row) * resolution_m;
  const Eigen::Vector3d a = FromUvw({u0, v0, depth_min_m});
  const Eigen::Vector3d b = FromUvw({u0 + resolution_m, v0 + resolution_m, depth_max_m});
  return Eigen::AlignedBox3d(a.cwiseMin(b), a.cwiseMax(b));
}

Eigen::Vector3d ProjectionGrid::CellCenter(int col, int row) const {
  return CellBounds(col, row).center();
}

std::span<const uint32_t> Projection::PointsInPixel(int col, int row) const {
  if (offsets.empty() || !grid.Contains(col, row)) return {};
  const size_t k = grid.PixelIndex(col, row);
  return std::span<const uint32_t>(point_index.data() + offsets[k], offsets[k + 1] - offsets[k]);
}

namespace {

double Percentile(std::vector<float> v, double p) {
  if (v.empty()) return 0.0;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(p / 100.0 * (v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
  return v[k];
}

}  // namespace

double PercentileZ(const PointCloud& cloud, double percentile) {
  std::vector<float> z;
  const size_t step = std::max<size_t>(1, cloud.size() / 200000);  // a sample is enough
  z.reserve(cloud.size() / step + 1);
  for (size_t i = 0; i < cloud.size(); i += step) z.push_back(cloud.points[i].z());
  return Percentile(std::move(z), percentile);
}

Result<Projection> ProjectOnGrid(const PointCloud& cloud, const ProjectionGrid& grid,
                                 bool keep_point_indices) {
  if (!(grid.resolution_m > 0) || grid.width_px <= 0 || grid.height_px <= 0)
    return Status::InvalidArgument("projection: grid needs a resolution > 0 and a size >= 1x1");
  const std::string invalid = cloud.Validate();
  if (!invalid.empty()) return Status::InvalidArgument("projection: " + invalid);
  Projection out;
  out.grid = grid;
  const int H = grid.height_px, W = grid.width_px;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  out.max_w = cv::Mat(H, W, CV_32F, cv::Scalar(nan));
  out.min_w = cv::Mat(H, W, CV_32F, cv::Scalar(nan));
  out.count = cv::Mat::zeros(H, W, CV_32S);
  const bool bev = grid.view == ProjectionView::kBev;
  const bool has_i = cloud.has_intensity();
  cv::Mat isum;
  double i_lo = 0, i_hi = 1;
  if (has_i) {
    isum = cv::Mat::zeros(H, W, CV_32F);
    i_lo = Percentile(cloud.intensity, 2.0);
    i_hi = Percentile(cloud.intensity, 98.0);
    if (i_hi <= i_lo) i_hi = i_lo + 1.0;
  }
  std::vector<int32_t> pixel_of(cloud.size(), -1);
  for (size_t i = 0; i < cloud.size(); ++i) {
    int c, r;
    if (!grid.ToPixel(cloud.points[i], &c, &r)) continue;
    pixel_of[i] = static_cast<int32_t>(grid.PixelIndex(c, r));
    const float w = bev ? cloud.points[i].z() : cloud.points[i].y();
    float& mx = out.max_w.at<float>(r, c);
    float& mn = out.min_w.at<float>(r, c);
    // BEV keeps the highest z on top; FV keeps the nearest (smallest y) depth.
    if (bev) {
      if (!(mx >= w)) mx = w;
      if (!(mn <= w)) mn = w;
    } else {
      if (!(mx <= w)) mx = w;
      if (!(mn >= w)) mn = w;
    }
    ++out.count.at<int32_t>(r, c);
    if (has_i) isum.at<float>(r, c) += cloud.intensity[i];
    ++out.points_projected;
  }
  // Normalisation over the box (seed 001: features normalised to [0,1] by the extrema).
  const double depth_span = std::max(1e-6, grid.depth_max_m - grid.depth_min_m);
  double n_max = 0;
  cv::minMaxLoc(out.count, nullptr, &n_max);
  const double log_n_max = std::log1p(std::max(1.0, n_max));
  out.height = cv::Mat::zeros(H, W, CV_32F);
  out.density = cv::Mat::zeros(H, W, CV_32F);
  if (has_i) out.intensity = cv::Mat::zeros(H, W, CV_32F);
  out.hsv = cv::Mat::zeros(H, W, CV_8UC3);
  for (int r = 0; r < H; ++r) {
    for (int c = 0; c < W; ++c) {
      const int n = out.count.at<int32_t>(r, c);
      if (n == 0) continue;
      const float w = out.max_w.at<float>(r, c);
      double h = bev ? (w - grid.depth_min_m) / depth_span : (grid.depth_max_m - w) / depth_span;
      h = std::clamp(h, 0.0, 1.0);
      const double d = std::log1p(n) / log_n_max;
      double v = 1.0;
      if (has_i) {
        v = std::clamp((isum.at<float>(r, c) / n - i_lo) / (i_hi - i_lo), 0.0, 1.0);
        out.intensity.at<float>(r, c) = static_cast<float>(v);
      }
      out.height.at<float>(r, c) = static_cast<float>(h);
      out.density.at<float>(r, c) = static_cast<float>(d);
      out.hsv.at<cv::Vec3b>(r, c) =
          cv::Vec3b(static_cast<uint8_t>(std::lround(120.0 * h)),
                    static_cast<uint8_t>(std::lround(255.0 * d)),
                    static_cast<uint8_t>(std::lround(std::max(1.0, 255.0 * v))));
    }
  }
  cv::cvtColor(out.hsv, out.bgr, cv::COLOR_HSV2BGR);
  if (keep_point_indices) {
    out.offsets.assign(grid.num_pixels() + 1, 0);
    for (int32_t k : pixel_of)
      if (k >= 0) ++out.offsets[static_cast<size_t>(k) + 1];
    for (size_t k = 1; k < out.offsets.size(); ++k) out.offsets[k] += out.offsets[k - 1];
    out.point_index.resize(out.points_projected);
    std::vector<uint32_t> fill(out.offsets.begin(), out.offsets.end() - 1);
    for (size_t i = 0; i < pixel_of.size(); ++i)
      if (pixel_of[i] >= 0) out.point_index[fill[static_cast<size_t>(pixel_of[i])]++] =
                                static_cast<uint32_t>(i);
  }
  return out;
}

Result<Projection> Project(const PointCloud& cloud, const ProjectionParams& params) {
  if (!(params.resolution_m > 0))
    return Status::InvalidArgument("projection: resolution must be > 0 m");
  Eigen::AlignedBox3d box = params.bounds;
  if (box.isEmpty()) {
    if (cloud.empty()) return Status::InvalidArgument("projection: empty cloud and no bounds");
    const Eigen::AlignedBox3f b = cloud.Bounds();
    box = Eigen::AlignedBox3d(b.min().cast<double>(), b.max().cast<double>());
  }
  if (!box.min().allFinite() || !box.max().allFinite())
    return Status::InvalidArgument("projection: bounds are not finite");
  const ProjectionGrid grid = ProjectionGrid::Covering(box, params.resolution_m, params.view);
  if (grid.num_pixels() > params.max_pixels)
    return Status::ResourceExhausted("projection: " + std::to_string(grid.width_px) + "x" +
                                     std::to_string(grid.height_px) + " pixels at " +
                                     std::to_string(params.resolution_m) +
                                     " m exceeds the limit of " +
                                     std::to_string(params.max_pixels));
  return ProjectOnGrid(cloud, grid, params.keep_point_indices);
}

cv::Mat BevFeatureImage(const Projection& bev, double ground_z_m, double height_range_m) {
  cv::Mat out = cv::Mat::zeros(bev.grid.height_px, bev.grid.width_px, CV_8U);
  const double scale = 255.0 / std::max(1e-3, height_range_m);
  for (int r = 0; r < out.rows; ++r)
    for (int c = 0; c < out.cols; ++c) {
      const float z = bev.max_w.at<float>(r, c);
      if (std::isnan(z)) continue;
      out.at<uint8_t>(r, c) =
          static_cast<uint8_t>(std::clamp((z - ground_z_m) * scale, 0.0, 255.0));
    }
  return out;
}

}  // namespace mapkeep::align
