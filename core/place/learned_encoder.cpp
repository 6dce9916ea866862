#include "core/place/learned_encoder.h"

#include <cmath>
#include <cstring>
#include <filesystem>

#include <opencv2/dnn.hpp>
#include <opencv2/imgproc.hpp>

namespace mapkeep::place {

struct OnnxPlaceEncoder::Impl {
  cv::dnn::Net net;
};

OnnxPlaceEncoder::OnnxPlaceEncoder() : impl_(std::make_unique<Impl>()) {}
OnnxPlaceEncoder::~OnnxPlaceEncoder() = default;

namespace {

Result<std::vector<float>> Forward(cv::dnn::Net& net, const cv::Mat& image) {
  try {
    const int sizes[4] = {1, 1, image.rows, image.cols};
    cv::Mat blob(4, sizes, CV_32F);
    std::memcpy(blob.ptr<float>(), image.ptr<float>(), sizeof(float) * image.total());
    net.setInput(blob);
    cv::Mat out = net.forward();
    if (out.empty() || out.depth() != CV_32F) return Status::InvalidArgument("model output is empty or not float32");
    cv::Mat flat = out.reshape(1, 1);
    return std::vector<float>(flat.begin<float>(), flat.end<float>());
  } catch (const cv::Exception& e) {
    return Status::InvalidArgument(std::string("model forward pass failed: ") + e.what());
  }
}

void Normalize(std::vector<float>& f) {
  double n = 0;
  for (float v : f) n += static_cast<double>(v) * v;
  n = std::sqrt(n);
  if (n > 0)
    for (float& v : f) v = static_cast<float>(v / n);
}

}  // namespace

Result<std::unique_ptr<OnnxPlaceEncoder>> OnnxPlaceEncoder::Load(const std::string& onnx_path, int image_size_px,
                                                                 int rotations) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(onnx_path, ec))
    return Status::NotFound(onnx_path + ": ONNX model file not found");
  std::unique_ptr<OnnxPlaceEncoder> enc(new OnnxPlaceEncoder());
  enc->image_size_ = image_size_px;
  enc->rotations_ = std::max(1, rotations);
  try {
    enc->impl_->net = cv::dnn::readNetFromONNX(onnx_path);
  } catch (const cv::Exception& e) {
    return Status::InvalidArgument(onnx_path + ": not a loadable ONNX model: " + e.what());
  }
  if (enc->impl_->net.empty()) return Status::InvalidArgument(onnx_path + ": ONNX model has no layers");
  cv::Mat blank(image_size_px, image_size_px, CV_32F, cv::Scalar(0));
  auto f = Forward(enc->impl_->net, blank);
  if (!f.ok()) return f.status().WithContext(onnx_path + " (expects input [1,1," + std::to_string(image_size_px) +
                                             "," + std::to_string(image_size_px) + "])");
  if (f->empty()) return Status::InvalidArgument(onnx_path + ": model produces an empty feature");
  enc->feature_size_ = static_cast<int>(f->size());
  return enc;
}

Result<std::vector<float>> OnnxPlaceEncoder::Encode(const BevImage& image) {
  if (image.size != image_size_)
    return Status::InvalidArgument("BEV image is " + std::to_string(image.size) + " px, model expects " +
                                   std::to_string(image_size_));
  cv::Mat img(image.size, image.size, CV_32F, const_cast<float*>(image.pixels.data()));
  std::vector<float> pooled;
  for (int r = 0; r < rotations_; ++r) {
    cv::Mat rotated;  // never an alias of img: warpAffine must not write into the caller's pixels
    if (r == 0) {
      rotated = img;
    } else {
      const cv::Point2f c(image.size * 0.5f, image.size * 0.5f);
      cv::warpAffine(img, rotated, cv::getRotationMatrix2D(c, 360.0 * r / rotations_, 1.0), img.size(),
                     cv::INTER_NEAREST);
    }
    auto f = Forward(impl_->net, rotated.isContinuous() ? rotated : rotated.clone());
    if (!f.ok()) return f.status();
    if (static_cast<int>(f->size()) != feature_size_) return Status::Internal("model feature size changed");
    if (pooled.empty()) pooled = *f;
    else
      for (size_t i = 0; i < pooled.size(); ++i) pooled[i] = std::max(pooled[i], (*f)[i]);
  }
  Normalize(pooled);
  return pooled;
}

float FeatureDistance(const std::vector<float>& a, const std::vector<float>& b) {
  if (a.size() != b.size() || a.empty()) return 2.0f;
  double dot = 0;
  for (size_t i = 0; i < a.size(); ++i) dot += static_cast<double>(a[i]) * b[i];
  return static_cast<float>(1.0 - dot);
}

}  // namespace mapkeep::place
