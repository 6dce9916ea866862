#include "core/place/descriptor.h"

#include <algorithm>
#include <cmath>
#include <complex>
#include <cstring>

#include "core/common/bytes.h"

namespace mapkeep::place {

PlaceDescriptor ComputeDescriptor(const BevImage& image, const DescriptorParams& params) {
  PlaceDescriptor d;
  d.rings = params.rings;
  d.sectors = params.sectors;
  d.harmonics = std::min(params.harmonics, params.sectors / 2 + 1);
  std::vector<float> polar(static_cast<size_t>(d.rings) * d.sectors, 0.0f);
  const float half = image.size * 0.5f;
  // Polar cell = max over the pixels whose centres fall in it; then fill empty inner cells by
  // sampling the pixel under the cell centre (inner rings hold fewer pixels than sectors).
  std::vector<uint8_t> touched(polar.size(), 0);
  for (int r = 0; r < image.size; ++r)
    for (int c = 0; c < image.size; ++c) {
      const float x = (c + 0.5f) - half, y = half - (r + 0.5f);
      const float rho = std::sqrt(x * x + y * y) / half;
      if (rho >= 1.0f) continue;
      float ang = std::atan2(y, x);
      if (ang < 0) ang += 2.0f * static_cast<float>(M_PI);
      const int ring = std::min(d.rings - 1, static_cast<int>(rho * d.rings));
      const int sec = std::min(d.sectors - 1, static_cast<int>(ang / (2.0f * static_cast<float>(M_PI)) * d.sectors));
      float& v = polar[static_cast<size_t>(ring) * d.sectors + sec];
      v = std::max(v, image.at(r, c));
      touched[static_cast<size_t>(ring) * d.sectors + sec] = 1;
    }
  for (int ring = 0; ring < d.rings; ++ring)
    for (int sec = 0; sec < d.sectors; ++sec) {
      const size_t i = static_cast<size_t>(ring) * d.sectors + sec;
      if (touched[i]) continue;
      const float rho = (ring + 0.5f) / d.rings * half;
      const float ang = (sec + 0.5f) / d.sectors * 2.0f * static_cast<float>(M_PI);
      const int c = static_cast<int>(half + rho * std::cos(ang));
      const int r = static_cast<int>(half - rho * std::sin(ang));
      if (r >= 0 && c >= 0 && r < image.size && c < image.size) polar[i] = image.at(r, c);
    }
  d.polar.resize(polar.size());
  for (size_t i = 0; i < polar.size(); ++i)
    d.polar[i] = static_cast<uint8_t>(std::lround(std::clamp(polar[i], 0.0f, 1.0f) * 255.0f));
  // Per-ring DFT magnitudes.
  d.spectrum.assign(static_cast<size_t>(d.rings) * d.harmonics, 0.0f);
  for (int ring = params.skip_rings; ring < d.rings; ++ring) {
    const float* row = &polar[static_cast<size_t>(ring) * d.sectors];
    for (int k = 0; k < d.harmonics; ++k) {
      std::complex<double> acc = 0;
      for (int s = 0; s < d.sectors; ++s) {
        const double a = -2.0 * M_PI * k * s / d.sectors;
        acc += static_cast<double>(row[s]) * std::complex<double>(std::cos(a), std::sin(a));
      }
      // Outer rings hold more area: weight by radius so that far structure counts more.
      d.spectrum[static_cast<size_t>(ring) * d.harmonics + k] =
          static_cast<float>(std::abs(acc) / d.sectors * std::sqrt((ring + 0.5) / d.rings));
    }
  }
  double norm = 0;
  for (float v : d.spectrum) norm += static_cast<double>(v) * v;
  norm = std::sqrt(norm);
  if (norm > 0)
    for (float& v : d.spectrum) v = static_cast<float>(v / norm);
  return d;
}

float DescriptorDistance(const PlaceDescriptor& a, const PlaceDescriptor& b) {
  if (a.spectrum.size() != b.spectrum.size() || a.spectrum.empty()) return 2.0f;
  double dot = 0;
  for (size_t i = 0; i < a.spectrum.size(); ++i) dot += static_cast<double>(a.spectrum[i]) * b.spectrum[i];
  return static_cast<float>(1.0 - dot);
}

double RelativeYaw(const PlaceDescriptor& query, const PlaceDescriptor& reference, float* score) {
  const int S = query.sectors, R = query.rings;
  if (S == 0 || S != reference.sectors || R != reference.rings) {
    if (score) *score = 0;
    return 0.0;
  }
  // Zero-mean rows so that the correlation measures shape, not fill.
  auto centred = [&](const std::vector<uint8_t>& p) {
    std::vector<float> out(p.size());
    double mean = 0;
    for (uint8_t v : p) mean += v;
    mean /= std::max<size_t>(1, p.size());
    for (size_t i = 0; i < p.size(); ++i) out[i] = static_cast<float>(p[i] - mean);
    return out;
  };
  const std::vector<float> q = centred(query.polar), ref = centred(reference.polar);
  double qn = 0, rn = 0;
  for (float v : q) qn += v * v;
  for (float v : ref) rn += v * v;
  std::vector<double> corr(S, 0.0);
  // Robot yaw psi in the reference frame: a query feature at robot-frame angle a lies at
  // reference angle a + psi, i.e. query sector s matches reference sector s + shift.
  for (int shift = 0; shift < S; ++shift) {
    double acc = 0;
    for (int r = 0; r < R; ++r) {
      const float* qr = &q[static_cast<size_t>(r) * S];
      const float* rr = &ref[static_cast<size_t>(r) * S];
      for (int s = 0; s < S; ++s) acc += qr[s] * rr[(s + shift) % S];
    }
    corr[shift] = acc;
  }
  const int best = static_cast<int>(std::max_element(corr.begin(), corr.end()) - corr.begin());
  const double cm = corr[(best + S - 1) % S], c0 = corr[best], cp = corr[(best + 1) % S];
  const double denom = cm - 2 * c0 + cp;
  const double frac = std::abs(denom) > 1e-12 ? std::clamp(0.5 * (cm - cp) / denom, -0.5, 0.5) : 0.0;
  if (score) *score = static_cast<float>(c0 / std::max(1e-9, std::sqrt(qn * rn)));
  double yaw = (best + frac) * 2.0 * M_PI / S;
  if (yaw > M_PI) yaw -= 2.0 * M_PI;
  return yaw;
}

namespace {
constexpr uint32_t kDescriptorMagic = 0x4450504Du;  // "MPPD"
template <typename T>
bool Get(const uint8_t* data, size_t size, size_t& off, T& v) {
  if (off > size || size - off < sizeof(T)) return false;
  std::memcpy(&v, data + off, sizeof(T));
  off += sizeof(T);
  return true;
}
}  // namespace

void AppendDescriptorBytes(const PlaceDescriptor& d, std::vector<uint8_t>& out) {
  PutBytes(out, kDescriptorMagic);
  PutBytes(out, static_cast<uint16_t>(d.rings));
  PutBytes(out, static_cast<uint16_t>(d.sectors));
  PutBytes(out, static_cast<uint16_t>(d.harmonics));
  for (float v : d.spectrum) PutBytes(out, v);
  out.insert(out.end(), d.polar.begin(), d.polar.end());
}

bool ParseDescriptorBytes(const uint8_t* data, size_t size, size_t& offset, PlaceDescriptor& d) {
  uint32_t magic = 0;
  uint16_t rings = 0, sectors = 0, harmonics = 0;
  if (!Get(data, size, offset, magic) || magic != kDescriptorMagic) return false;
  if (!Get(data, size, offset, rings) || !Get(data, size, offset, sectors) ||
      !Get(data, size, offset, harmonics))
    return false;
  if (rings == 0 || sectors == 0 || rings > 256 || sectors > 1024 || harmonics > sectors) return false;
  const size_t ns = static_cast<size_t>(rings) * harmonics, np = static_cast<size_t>(rings) * sectors;
  if (size - offset < ns * sizeof(float) + np) return false;
  d.rings = rings;
  d.sectors = sectors;
  d.harmonics = harmonics;
  d.spectrum.resize(ns);
  for (size_t i = 0; i < ns; ++i) Get(data, size, offset, d.spectrum[i]);
  d.polar.assign(data + offset, data + offset + np);
  offset += np;
  return true;
}

}  // namespace mapkeep::place
