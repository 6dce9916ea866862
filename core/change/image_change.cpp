#include "core/change/image_change.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>

#include <opencv2/core.hpp>
#include <opencv2/dnn.hpp>
#include <opencv2/imgproc.hpp>

#include "core/align/projection.h"

namespace mapkeep::change {

namespace {

constexpr float kEmpty = -1e9f;  // "no point" in filled height images
constexpr int kTile = 512;

// max_w with NaN -> kEmpty.
cv::Mat Filled(const cv::Mat& max_w) {
  cv::Mat out = max_w.clone();
  for (int r = 0; r < out.rows; ++r) {
    float* row = out.ptr<float>(r);
    for (int c = 0; c < out.cols; ++c)
      if (!std::isfinite(row[c])) row[c] = kEmpty;
  }
  return out;
}

cv::Mat MaxFilter(const cv::Mat& filled, int k) {
  if (k <= 1) return filled.clone();
  cv::Mat out;
  cv::dilate(filled, out, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(k, k)));
  return out;
}

// Closing, optional opening, then connected components under min_area dropped. mask: CV_8U 0/255.
void CleanMask(cv::Mat& mask, const ImageChangeParams& p, size_t* kept, size_t* dropped) {
  if (p.morph_kernel_px > 1) {
    const cv::Mat k = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(p.morph_kernel_px, p.morph_kernel_px));
    cv::morphologyEx(mask, mask, cv::MORPH_CLOSE, k);
  }
  if (p.open_kernel_px > 1) {
    const cv::Mat k = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(p.open_kernel_px, p.open_kernel_px));
    cv::morphologyEx(mask, mask, cv::MORPH_OPEN, k);
  }
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8, CV_32S);
  std::vector<uint8_t> keep(static_cast<size_t>(n), 0);
  for (int i = 1; i < n; ++i) {
    keep[i] = stats.at<int>(i, cv::CC_STAT_AREA) >= p.min_area_px;
    (keep[i] ? *kept : *dropped) += 1;
  }
  for (int r = 0; r < mask.rows; ++r) {
    uint8_t* m = mask.ptr<uint8_t>(r);
    const int* l = labels.ptr<int>(r);
    for (int c = 0; c < mask.cols; ++c) m[c] = (l[c] > 0 && keep[l[c]]) ? 255 : 0;
  }
}

double Median(std::vector<float>& v) {
  if (v.empty()) return 0.0;
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  return v[mid];
}

// The learned detector's input: 1x4xHxW per the contract in the header.
cv::Mat ContractInput(const align::Projection& pp, const align::Projection& ps, float z0, float z1,
                      int r0, int c0) {
  const int sz[4] = {1, 4, kTile, kTile};
  cv::Mat blob(4, sz, CV_32F, cv::Scalar(0));
  double nmax = 1.0, tmp = 0.0;
  cv::minMaxLoc(pp.count, nullptr, &tmp);
  nmax = std::max(nmax, tmp);
  cv::minMaxLoc(ps.count, nullptr, &tmp);
  nmax = std::max(nmax, tmp);
  const float inv_z = z1 > z0 ? 1.0f / (z1 - z0) : 1.0f;
  const float inv_n = static_cast<float>(1.0 / std::log1p(nmax));
  const align::Projection* src[2] = {&pp, &ps};
  for (int m = 0; m < 2; ++m)
    for (int r = 0; r < kTile; ++r)
      for (int c = 0; c < kTile; ++c) {
        const int rr = r0 + r, cc = c0 + c;
        if (rr >= pp.max_w.rows || cc >= pp.max_w.cols) continue;
        const float z = src[m]->max_w.at<float>(rr, cc);
        const int n = src[m]->count.at<int>(rr, cc);
        if (!std::isfinite(z) || n == 0) continue;
        blob.ptr<float>(0, 2 * m)[r * kTile + c] = std::clamp((z - z0) * inv_z, 0.0f, 1.0f);
        blob.ptr<float>(0, 2 * m + 1)[r * kTile + c] = std::log1p(static_cast<float>(n)) * inv_n;
      }
  return blob;
}

Result<cv::dnn::Net> LoadNet(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec))
    return Status::NotFound("change model " + path + ": no such file");
  try {
    cv::dnn::Net net = cv::dnn::readNetFromONNX(path);
    if (net.empty()) return Status::InvalidArgument("change model " + path + ": OpenCV loaded an empty network");
    return net;
  } catch (const cv::Exception& e) {
    return Status::InvalidArgument("change model " + path + ": not a loadable ONNX model (" + e.msg + ")");
  }
}

// Runs the net on one tile; returns the HxW change probability.
Result<cv::Mat> RunTile(cv::dnn::Net& net, const cv::Mat& blob, const std::string& path) {
  try {
    net.setInput(blob);
    cv::Mat out = net.forward();
    if (out.dims != 4 || out.size[0] != 1 || (out.size[1] != 1 && out.size[1] != 2) ||
        out.size[2] != kTile || out.size[3] != kTile)
      return Status::InvalidArgument("change model " + path +
                                     ": output must be 1x1x512x512 or 1x2x512x512 (see image_change.h)");
    const int ch = out.size[1] == 2 ? 1 : 0;
    return cv::Mat(kTile, kTile, CV_32F, out.ptr<float>(0, ch)).clone();
  } catch (const cv::Exception& e) {
    return Status::InvalidArgument("change model " + path + ": inference failed on a 1x4x512x512 input (" +
                                   e.msg + ")");
  }
}

}  // namespace

Status CheckChangeModel(const std::string& onnx_path) {
  MAPKEEP_ASSIGN_OR_RETURN(cv::dnn::Net net, LoadNet(onnx_path));
  const int sz[4] = {1, 4, kTile, kTile};
  cv::Mat blob(4, sz, CV_32F, cv::Scalar(0));
  auto r = RunTile(net, blob, onnx_path);
  return r.ok() ? Status::Ok() : r.status();
}

Result<ImageChangeResult> DetectImageChanges(const PointCloud& prior, const PointCloud& session,
                                             const ObservedRegion& session_observed,
                                             const ObservedRegion& prior_observed,
                                             const ImageChangeParams& p) {
  if (!(p.resolution_m > 0)) return Status::InvalidArgument("image change: resolution_m must be > 0");
  if (p.min_area_px < 0 || p.morph_kernel_px < 1 || p.open_kernel_px < 1 || p.neighbourhood_px < 1)
    return Status::InvalidArgument("image change: kernel sizes must be >= 1 and min_area_px >= 0");
  if (prior.empty() && session.empty()) return Status::InvalidArgument("image change: both maps are empty");
  ImageChangeResult res;
  Eigen::AlignedBox3f bf = prior.Bounds();
  bf.extend(session.Bounds());
  const Eigen::AlignedBox3d box(bf.min().cast<double>() - Eigen::Vector3d::Constant(0.01),
                                bf.max().cast<double>() + Eigen::Vector3d::Constant(0.01));
  const align::ProjectionGrid grid = align::ProjectionGrid::Covering(box, p.resolution_m, align::ProjectionView::kBev);
  if (grid.num_pixels() > p.max_pixels)
    return Status::ResourceExhausted("image change: " + std::to_string(grid.width_px) + "x" +
                                     std::to_string(grid.height_px) + " pixels exceed max_pixels; raise resolution_m");
  res.width_px = grid.width_px;
  res.height_px = grid.height_px;
  res.resolution_m = grid.resolution_m;
  res.origin_x_m = grid.origin_u_m;
  res.origin_y_m = grid.origin_v_m;
  MAPKEEP_ASSIGN_OR_RETURN(align::Projection pp, align::ProjectOnGrid(prior, grid, true));
  MAPKEEP_ASSIGN_OR_RETURN(align::Projection ps, align::ProjectOnGrid(session, grid, true));
  const cv::Mat P = Filled(pp.max_w), S = Filled(ps.max_w);
  // Ground: the lowest point of either map within ground_window_px (a min filter over both
  // maps' min z). An empty pixel of one map counts as ground level, so sparse sampling of the
  // ground (gaps between beam rings) is never taken for change.
  cv::Mat G;
  {
    cv::Mat lo(P.rows, P.cols, CV_32F);
    for (int r = 0; r < P.rows; ++r)
      for (int c = 0; c < P.cols; ++c) {
        const float a = pp.min_w.at<float>(r, c), b = ps.min_w.at<float>(r, c);
        float v = 1e9f;
        if (std::isfinite(a)) v = std::min(v, a);
        if (std::isfinite(b)) v = std::min(v, b);
        lo.at<float>(r, c) = v;
      }
    const int k = std::max(1, p.ground_window_px | 1);
    cv::erode(lo, G, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(k, k)));
  }
  const cv::Mat Pn = MaxFilter(P, p.neighbourhood_px), Sn = MaxFilter(S, p.neighbourhood_px);
  // Effective "other map" height: its neighbourhood max, or the ground where it is empty.
  auto eff = [&](const cv::Mat& n, int r, int c) {
    const float v = n.at<float>(r, c), g = G.at<float>(r, c);
    return v > kEmpty ? std::max(v, g < 1e8f ? g : v) : (g < 1e8f ? g : kEmpty);
  };

  // Adaptive threshold over pixels occupied in both.
  std::vector<float> diffs;
  for (int r = 0; r < P.rows; ++r)
    for (int c = 0; c < P.cols; ++c)
      if (P.at<float>(r, c) > kEmpty && S.at<float>(r, c) > kEmpty)
        diffs.push_back(std::abs(P.at<float>(r, c) - S.at<float>(r, c)));
  res.compared_pixels = diffs.size();
  {
    const double med = Median(diffs);
    for (float& d : diffs) d = static_cast<float>(std::abs(d - med));
    const double mad = Median(diffs);
    res.height_threshold_m = std::max<double>(p.min_height_change_m, med + p.adaptive_k * 1.4826 * mad);
  }
  const float thr = static_cast<float>(res.height_threshold_m);
  const float margin = p.point_height_margin_m;

  // Does the session observe any prior point of this pixel standing above `floor_z`?
  auto session_saw_prior = [&](int c, int r, float floor_z) {
    for (uint32_t i : pp.PointsInPixel(c, r))
      if (prior.points[i].z() > floor_z && session_observed.Contains(prior.points[i])) return true;
    return false;
  };
  auto prior_saw_session = [&](int c, int r, float floor_z) {
    for (uint32_t i : ps.PointsInPixel(c, r))
      if (session.points[i].z() > floor_z && prior_observed.Contains(session.points[i])) return true;
    return false;
  };

  cv::Mat removed(P.rows, P.cols, CV_8U, cv::Scalar(0)), added(P.rows, P.cols, CV_8U, cv::Scalar(0));
  if (p.kind == ImageDetectorKind::kClassical) {
    for (int r = 0; r < P.rows; ++r)
      for (int c = 0; c < P.cols; ++c) {
        const float pz = P.at<float>(r, c), sz = S.at<float>(r, c);
        const float pe = eff(Pn, r, c), se = eff(Sn, r, c);
        if (pz > kEmpty && pz - se > thr && session_saw_prior(c, r, se + margin)) removed.at<uint8_t>(r, c) = 255;
        if (sz > kEmpty && sz - pe > thr && prior_saw_session(c, r, pe + margin)) added.at<uint8_t>(r, c) = 255;
      }
  } else {
    if (p.onnx_model_path.empty())
      return Status::InvalidArgument("image change: the learned detector needs onnx_model_path");
    MAPKEEP_ASSIGN_OR_RETURN(cv::dnn::Net net, LoadNet(p.onnx_model_path));
    const float z0 = bf.min().z(), z1 = bf.max().z();
    for (int r0 = 0; r0 < P.rows; r0 += kTile)
      for (int c0 = 0; c0 < P.cols; c0 += kTile) {
        // Tiles at the far edges are shifted back to stay inside when the image is large enough.
        const int rr0 = std::max(0, std::min(r0, P.rows - kTile)), cc0 = std::max(0, std::min(c0, P.cols - kTile));
        const cv::Mat blob = ContractInput(pp, ps, z0, z1, rr0, cc0);
        MAPKEEP_ASSIGN_OR_RETURN(cv::Mat prob, RunTile(net, blob, p.onnx_model_path));
        for (int r = 0; r < kTile && rr0 + r < P.rows; ++r)
          for (int c = 0; c < kTile && cc0 + c < P.cols; ++c) {
            if (prob.at<float>(r, c) <= p.learned_threshold) continue;
            const int R = rr0 + r, C = cc0 + c;
            const float pz = P.at<float>(R, C), sz = S.at<float>(R, C);
            if (pz > kEmpty && (sz <= kEmpty || pz > sz)) removed.at<uint8_t>(R, C) = 255;
            else if (sz > kEmpty) added.at<uint8_t>(R, C) = 255;
          }
      }
  }
  CleanMask(removed, p, &res.components_kept, &res.components_dropped);
  CleanMask(added, p, &res.components_kept, &res.components_dropped);
  res.mask.assign(grid.num_pixels(), 0);
  for (int r = 0; r < P.rows; ++r)
    for (int c = 0; c < P.cols; ++c) {
      const size_t k = grid.PixelIndex(c, r);
      if (removed.at<uint8_t>(r, c)) res.mask[k] = 1, ++res.removed_pixels;
      else if (added.at<uint8_t>(r, c)) res.mask[k] = 2, ++res.added_pixels;
    }
  const size_t changed = res.removed_pixels + res.added_pixels;
  size_t changed_not_compared = 0;
  for (int r = 0; r < P.rows; ++r)
    for (int c = 0; c < P.cols; ++c)
      if (res.mask[grid.PixelIndex(c, r)] && !(P.at<float>(r, c) > kEmpty && S.at<float>(r, c) > kEmpty))
        ++changed_not_compared;
  const size_t denom = res.compared_pixels + changed_not_compared;
  res.change_area_ratio = denom ? double(changed) / denom : 0.0;

  // Back-projection to points.
  res.prior_class.assign(prior.size(), 0);
  res.session_class.assign(session.size(), 0);
  for (size_t i = 0; i < prior.size(); ++i) {
    int c = 0, r = 0;
    const Eigen::Vector3f& q = prior.points[i];
    const bool in = grid.ToPixel(q, &c, &r);
    const bool seen = session_observed.Contains(q);
    ChangeClass cls = seen ? ChangeClass::kCoExisting : ChangeClass::kPreviouslyExplored;
    if (in && seen && res.mask[grid.PixelIndex(c, r)] == 1 && q.z() > eff(Sn, r, c) + margin)
      cls = ChangeClass::kObsolete;
    res.prior_class[i] = static_cast<uint8_t>(cls);
  }
  for (size_t i = 0; i < session.size(); ++i) {
    int c = 0, r = 0;
    const Eigen::Vector3f& q = session.points[i];
    ChangeClass cls = ChangeClass::kCoExisting;
    if (!prior_observed.Contains(q)) {
      cls = ChangeClass::kNewlyExplored;
    } else if (grid.ToPixel(q, &c, &r) && res.mask[grid.PixelIndex(c, r)] == 2 &&
               q.z() > eff(Pn, r, c) + margin) {
      cls = ChangeClass::kEmerging;
    }
    res.session_class[i] = static_cast<uint8_t>(cls);
  }
  return res;
}

Result<MapUpdate> UpdateMapFromImage(const PointCloud& prior, const PointCloud& session,
                                     const ImageChangeResult& ch) {
  if (ch.prior_class.size() != prior.size() || ch.session_class.size() != session.size())
    return Status::InvalidArgument("image map update: the change result was computed on other clouds");
  const auto kOb = static_cast<uint8_t>(ChangeClass::kObsolete);
  const auto kEm = static_cast<uint8_t>(ChangeClass::kEmerging);
  const auto kNe = static_cast<uint8_t>(ChangeClass::kNewlyExplored);
  std::vector<uint8_t> pk(prior.size()), pd(prior.size()), sk(session.size()), sd(session.size());
  for (size_t i = 0; i < prior.size(); ++i) pk[i] = ch.prior_class[i] != kOb, pd[i] = !pk[i];
  for (size_t i = 0; i < session.size(); ++i)
    sk[i] = ch.session_class[i] == kEm || ch.session_class[i] == kNe, sd[i] = ch.session_class[i] == kEm;
  PointCloud p = prior, s = session;
  p.change = ch.prior_class;
  s.change = ch.session_class;
  MapUpdate out;
  out.lifelong_map = p.Filter(pk);
  out.lifelong_map.Append(s.Filter(sk));
  out.delta_map = p.Filter(pd);
  out.delta_map.Append(s.Filter(sd));
  for (size_t i = 0; i < session.size(); ++i) out.session_points_dropped_coexisting += !sk[i];
  for (uint8_t c : out.lifelong_map.change) ++out.lifelong_point_counts[c];
  for (uint8_t c : out.delta_map.change) ++out.delta_point_counts[c];
  return out;
}

}  // namespace mapkeep::change
