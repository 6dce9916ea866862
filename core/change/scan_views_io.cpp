// ScanViews kept between sessions: thinning, region selection and the binary form
// (observation.h documents the layout).

#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>

#include "core/change/observation.h"
#include "core/common/bytes.h"

namespace mapkeep::change {
namespace {

constexpr char kMagic[4] = {'M', 'K', 'S', 'V'};
constexpr uint32_t kFormat = 1;
constexpr uint16_t kNoReturnCode = 0xFFFF;
constexpr float kMaxStoredRangeM = 655.34f;  // u16 centimetres below the no-return code

void PutVarint(std::vector<uint8_t>& out, uint32_t v) {
  while (v >= 0x80) {
    out.push_back(static_cast<uint8_t>(v | 0x80));
    v >>= 7;
  }
  out.push_back(static_cast<uint8_t>(v));
}

bool GetVarint(ByteReader& r, uint32_t* v) {
  uint32_t out = 0;
  for (int shift = 0; shift < 35; shift += 7) {
    uint8_t b;
    if (!r.Get(&b)) return false;
    out |= static_cast<uint32_t>(b & 0x7F) << shift;
    if (!(b & 0x80)) {
      *v = out;
      return true;
    }
  }
  return false;
}

// Can a view from `origin` see into `box`: its reach is its longest return (or no-return range).
bool Reaches(const Eigen::Vector3f& origin, float max_range, float no_return_range, const Eigen::AlignedBox2d& box) {
  const Eigen::Vector2d o = origin.head<2>().cast<double>();
  const double reach = std::max(max_range, no_return_range);
  return Eigen::AlignedBox2d(o.array() - reach, o.array() + reach).intersects(box);
}

}  // namespace

Status ScanViews::AppendThinned(ScanViews newer, float spacing_m) {
  if (!(spacing_m > 0)) return Append(std::move(newer));
  const float s2 = spacing_m * spacing_m;
  std::vector<View> taken;
  for (View& v : newer.views_) {
    if (v.n_el == 0) continue;
    bool near = false;
    for (const View& t : taken) near = near || (t.origin - v.origin).squaredNorm() < s2;
    if (!near) taken.push_back(std::move(v));
  }
  newer.views_ = std::move(taken);
  if (!views_.empty() && !newer.views_.empty()) {
    std::vector<View> kept;
    for (View& v : views_) {
      bool replaced = false;
      for (const View& t : newer.views_) replaced = replaced || (t.origin - v.origin).squaredNorm() < s2;
      if (!replaced) kept.push_back(std::move(v));
    }
    views_ = std::move(kept);  // all replaced: Append takes the newer set with its parameters
  }
  return Append(std::move(newer));
}

ScanViews ScanViews::Within(const Eigen::AlignedBox2d& box) const {
  ScanViews out;
  out.params_ = params_;
  out.inv_pixel_rad_ = inv_pixel_rad_;
  out.n_az_ = n_az_;
  for (const View& v : views_)
    if (Reaches(v.origin, v.max_range, v.no_return_range, box)) out.views_.push_back(v);
  return out;
}

namespace {
// The header of the serialised set, and of each view the byte range of its pixels.
struct ParsedViews {
  float pixel_deg = 0;
  uint32_t n_az = 0;
  uint8_t has_sub = 0;
  struct Span {
    Eigen::Vector3f origin = Eigen::Vector3f::Zero();
    int32_t el_lo = 0;
    uint32_t n_el = 0, num_pixels = 0;
    float max_range = 0, no_return_range = 0;
    size_t begin = 0, end = 0;  // the whole view (header and pixels), offsets into the bytes
    size_t pixels = 0;          // where its pixels start
  };
  std::vector<Span> views;
  size_t body_end = 0;  // where the checksum starts
};

constexpr size_t kSetHeader = 4 + 4 + 4 + 4 + 1 + 8;
constexpr size_t kViewHeader = 12 + 4 + 4 + 4 + 4 + 4;

int AzimuthPixels(float pixel_deg) {
  return std::max(1, static_cast<int>(std::ceil(2 * M_PI / (pixel_deg * M_PI / 180.0))));
}

// Checks the checksum and the layout, walking every view's pixels (gaps and codes) without
// decoding them into images.
Result<ParsedViews> ParseViews(const uint8_t* data, size_t size) {
  const std::string what = "sight lines: ";
  if (size < kSetHeader + 8) return Status::Corruption(what + "truncated (" + std::to_string(size) + " bytes)");
  if (std::memcmp(data, kMagic, 4) != 0) return Status::Corruption(what + "bad magic (not a sight-line attachment)");
  if (LoadBytes<uint64_t>(data + size - 8) != Fnv1a64(data, size - 8))
    return Status::Corruption(what + "checksum mismatch");
  ByteReader r(data + 4, size - 12);
  uint32_t format = 0;
  uint64_t num_views = 0;
  ParsedViews p;
  r.Get(&format);
  r.Get(&p.pixel_deg);
  r.Get(&p.n_az);
  r.Get(&p.has_sub);
  r.Get(&num_views);
  if (format != kFormat) return Status::Unsupported(what + "format version " + std::to_string(format));
  if (!(p.pixel_deg > 0.0f && p.pixel_deg <= 10.0f)) return Status::Corruption(what + "pixel size out of (0, 10] deg");
  if (num_views > 0 && p.n_az != static_cast<uint32_t>(AzimuthPixels(p.pixel_deg)))  // an empty set keeps no grid
    return Status::Corruption(what + std::to_string(p.n_az) + " azimuth pixels for " + std::to_string(p.pixel_deg) +
                              " deg pixels (expected " + std::to_string(AzimuthPixels(p.pixel_deg)) + ")");
  if (num_views > r.remaining() / kViewHeader) return Status::Corruption(what + "view count exceeds the data");
  const int max_el = static_cast<int>(std::ceil(180.0 / p.pixel_deg)) + 1;
  const size_t pixel_bytes = p.has_sub ? 5 : 3;  // at least: a 1-byte gap, the range, the sub-pixel
  p.views.resize(num_views);
  for (uint64_t k = 0; k < num_views; ++k) {
    ParsedViews::Span& v = p.views[k];
    const std::string at = what + "view " + std::to_string(k) + ": ";
    v.begin = 4 + r.pos();
    if (!r.Get(&v.origin.x()) || !r.Get(&v.origin.y()) || !r.Get(&v.origin.z()) || !r.Get(&v.el_lo) ||
        !r.Get(&v.n_el) || !r.Get(&v.max_range) || !r.Get(&v.no_return_range) || !r.Get(&v.num_pixels))
      return Status::Corruption(at + "truncated header");
    if (!v.origin.allFinite() || !std::isfinite(v.max_range) || !std::isfinite(v.no_return_range) ||
        v.max_range < 0 || v.no_return_range < 0)
      return Status::Corruption(at + "non-finite or negative origin or range");
    if (v.n_el > static_cast<uint32_t>(max_el) || v.el_lo < 0 || v.el_lo + static_cast<int64_t>(v.n_el) > max_el)
      return Status::Corruption(at + "elevation rows [" + std::to_string(v.el_lo) + ", +" + std::to_string(v.n_el) +
                                ") outside the sphere's " + std::to_string(max_el));
    const size_t cells = static_cast<size_t>(v.n_el) * p.n_az;
    if (v.num_pixels > cells || v.num_pixels > r.remaining() / pixel_bytes)
      return Status::Corruption(at + std::to_string(v.num_pixels) + " pixels exceed the image or the data");
    v.pixels = 4 + r.pos();
    size_t i = 0;
    for (uint32_t j = 0; j < v.num_pixels; ++j) {
      uint32_t gap = 0;
      uint16_t code = 0;
      uint8_t sub[2];
      if (!GetVarint(r, &gap) || !r.Get(&code) || (p.has_sub && (!r.Get(&sub[0]) || !r.Get(&sub[1]))))
        return Status::Corruption(at + "truncated pixels");
      i = j == 0 ? gap : i + 1 + static_cast<size_t>(gap);
      if (i >= cells) return Status::Corruption(at + "pixel " + std::to_string(i) + " outside its " + std::to_string(cells));
      if (code == 0) return Status::Corruption(at + "zero range at pixel " + std::to_string(i));
    }
    v.end = 4 + r.pos();
  }
  if (r.remaining() != 0) return Status::Corruption(what + std::to_string(r.remaining()) + " trailing bytes");
  p.body_end = size - 8;
  return p;
}

void PutViewHeader(std::vector<uint8_t>& out, const Eigen::Vector3f& origin, int32_t el_lo, uint32_t n_el,
                   float max_range, float no_return_range, uint32_t num_pixels) {
  PutBytes(out, origin.x());
  PutBytes(out, origin.y());
  PutBytes(out, origin.z());
  PutBytes(out, el_lo);
  PutBytes(out, n_el);
  PutBytes(out, max_range);
  PutBytes(out, no_return_range);
  PutBytes(out, num_pixels);
}

void PutSetHeader(std::vector<uint8_t>& out, float pixel_deg, uint32_t n_az, uint8_t has_sub, uint64_t num_views) {
  for (char c : kMagic) PutBytes(out, static_cast<uint8_t>(c));
  PutBytes(out, kFormat);
  PutBytes(out, pixel_deg);
  PutBytes(out, n_az);
  PutBytes(out, has_sub);
  PutBytes(out, num_views);
}
}  // namespace

bool ScanViews::HasSubPixels() const {
  bool has_sub = !views_.empty();
  for (const View& v : views_) has_sub = has_sub && (v.n_el == 0 || !v.sub.empty());
  return has_sub;
}

void ScanViews::SerializeViews(std::vector<uint8_t>& out, bool has_sub) const {
  for (const View& v : views_) {
    uint32_t n = 0;
    for (float r : v.range) n += r != 0.0f;
    PutViewHeader(out, v.origin, v.el_lo, static_cast<uint32_t>(v.n_el), v.max_range, v.no_return_range, n);
    uint32_t last = 0;
    bool first = true;
    for (size_t i = 0; i < v.range.size(); ++i) {
      const float r = v.range[i];
      if (r == 0.0f) continue;
      PutVarint(out, static_cast<uint32_t>(i) - (first ? 0 : last + 1));
      last = static_cast<uint32_t>(i);
      first = false;
      const uint16_t code = r < 0.0f ? kNoReturnCode
                                     : static_cast<uint16_t>(std::clamp(std::lround(std::min(r, kMaxStoredRangeM) * 100.0f),
                                                                        1L, static_cast<long>(kNoReturnCode - 1)));
      PutBytes(out, code);
      if (has_sub) {
        PutBytes(out, v.sub[i][0]);
        PutBytes(out, v.sub[i][1]);
      }
    }
  }
}

std::vector<uint8_t> ScanViews::Serialize() const {
  std::vector<uint8_t> out;
  const bool has_sub = HasSubPixels();
  PutSetHeader(out, params_.pixel_deg, static_cast<uint32_t>(n_az_), has_sub, views_.size());
  SerializeViews(out, has_sub);
  PutBytes(out, Fnv1a64(out.data(), out.size()));
  return out;
}

Result<ScanViews> ScanViews::Deserialize(const uint8_t* data, size_t size, const ScanViewParams& params,
                                         const Eigen::AlignedBox2d* within) {
  MAPKEEP_ASSIGN_OR_RETURN(const ParsedViews p, ParseViews(data, size));
  ScanViews sv;
  sv.params_ = params;
  sv.params_.pixel_deg = p.pixel_deg;
  sv.inv_pixel_rad_ = static_cast<float>(1.0 / (p.pixel_deg * M_PI / 180.0));
  sv.n_az_ = AzimuthPixels(p.pixel_deg);
  for (const ParsedViews::Span& s : p.views) {
    if (within && !Reaches(s.origin, s.max_range, s.no_return_range, *within)) continue;
    View& v = sv.views_.emplace_back();
    v.origin = s.origin;
    v.el_lo = s.el_lo;
    v.n_el = static_cast<int>(s.n_el);
    v.max_range = s.max_range;
    v.no_return_range = s.no_return_range;
    v.range.assign(static_cast<size_t>(s.n_el) * sv.n_az_, 0.0f);
    if (p.has_sub) v.sub.assign(v.range.size(), {0, 0});
    ByteReader r(data + s.pixels, s.end - s.pixels);  // checked by ParseViews
    size_t i = 0;
    for (uint32_t j = 0; j < s.num_pixels; ++j) {
      uint32_t gap = 0;
      uint16_t code = 0;
      GetVarint(r, &gap);
      r.Get(&code);
      i = j == 0 ? gap : i + 1 + static_cast<size_t>(gap);
      v.range[i] = code == kNoReturnCode ? -v.no_return_range : code * 0.01f;
      if (p.has_sub) {
        r.Get(&v.sub[i][0]);
        r.Get(&v.sub[i][1]);
      }
    }
  }
  return sv;
}

Result<std::vector<uint8_t>> ScanViews::AppendSerialized(const uint8_t* base, size_t size, ScanViews newer,
                                                         float spacing_m) {
  ScanViews thinned;
  MAPKEEP_RETURN_IF_ERROR(thinned.AppendThinned(std::move(newer), spacing_m));
  if (size == 0) return thinned.Serialize();
  MAPKEEP_ASSIGN_OR_RETURN(const ParsedViews p, ParseViews(base, size));
  if (p.views.empty()) return thinned.Serialize();
  if (thinned.empty()) return std::vector<uint8_t>(base, base + size);
  if (p.pixel_deg != thinned.params_.pixel_deg)
    return Status::InvalidArgument("sight lines: cannot join views of " + std::to_string(thinned.params_.pixel_deg) +
                                   " deg pixels to stored views of " + std::to_string(p.pixel_deg) + " deg pixels");
  const bool has_sub = p.has_sub && thinned.HasSubPixels();
  if (has_sub != static_cast<bool>(p.has_sub))
    return Status::InvalidArgument("sight lines: the stored views keep where in its pixel each return fell, the new "
                                   "ones do not (ScanViewParams::through_radius_m)");
  const float s2 = spacing_m * spacing_m;
  std::vector<uint8_t> out;
  std::vector<const ParsedViews::Span*> kept;
  for (const ParsedViews::Span& s : p.views) {
    bool replaced = false;
    for (const View& t : thinned.views_) replaced = replaced || (spacing_m > 0 && (t.origin - s.origin).squaredNorm() < s2);
    if (!replaced) kept.push_back(&s);
  }
  PutSetHeader(out, p.pixel_deg, p.n_az, p.has_sub, kept.size() + thinned.views_.size());
  for (const ParsedViews::Span* s : kept) out.insert(out.end(), base + s->begin, base + s->end);
  thinned.SerializeViews(out, has_sub);
  PutBytes(out, Fnv1a64(out.data(), out.size()));
  return out;
}

}  // namespace mapkeep::change
