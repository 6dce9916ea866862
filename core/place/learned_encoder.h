#pragma once
// Learned place encoders (seed 002 II.B, "stable adversarial feature learning"): a
// user-provided ONNX model run through OpenCV's dnn module.
//
// Contract of the ONNX model:
//   input  "bev": float32 tensor [1, 1, S, S], the DOM bird's-eye image (BevImage pixels,
//          row-major, values in [0, 1], S = DomParams::image_size_px, 64 by default), in the
//          gravity-aligned robot frame;
//   output: the first output, float32 [1, D] (or any shape with D elements), the place feature.
// mapkeep L2-normalises the feature and compares features by 1 - cosine. A model that is not
// heading invariant by itself can be made so by `rotations` > 1: the image is encoded at that
// many evenly spaced headings and the features are max-pooled element-wise (the paper's joint
// multi-bin features).

#include <memory>
#include <string>
#include <vector>

#include "core/common/status.h"
#include "core/place/dom.h"

namespace mapkeep::place {

class OnnxPlaceEncoder {
 public:
  /// Loads and checks the model (one forward pass on a blank image). Errors name the file.
  static Result<std::unique_ptr<OnnxPlaceEncoder>> Load(const std::string& onnx_path, int image_size_px = 64,
                                                        int rotations = 1);
  ~OnnxPlaceEncoder();

  /// The L2-normalised feature of one BEV image.
  Result<std::vector<float>> Encode(const BevImage& image);
  int feature_size() const { return feature_size_; }

 private:
  OnnxPlaceEncoder();
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int image_size_ = 64;
  int rotations_ = 1;
  int feature_size_ = 0;
};

/// 1 - cosine of two L2-normalised features (2 when sizes differ).
float FeatureDistance(const std::vector<float>& a, const std::vector<float>& b);

}  // namespace mapkeep::place
