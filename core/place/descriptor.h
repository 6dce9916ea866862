#pragma once
// Heading-invariant place descriptors from DOM bird's-eye images (seed 002 II.B, handcrafted
// counterpart of the learned PFL features).
//
// The BEV image is resampled into a polar grid (rings x sectors) around the robot. A rotation of
// the robot is a circular shift along the sectors, so the magnitude of each ring's discrete
// Fourier transform over the sectors is rotation invariant; the first `harmonics` magnitudes
// of every ring form the descriptor (L2-normalised). The polar grid itself is kept (uint8) so
// that the relative heading of a match is recovered by circular cross-correlation — the
// descriptor finds the place, the polar grid gives the yaw for the alignment's initial guess.
// The paper's "joint 8-bin features" (features of 8 heading bins combined) are subsumed: the
// spectrum magnitude is invariant to every heading, not only to 8 of them.

#include <cstdint>
#include <vector>

#include "core/place/dom.h"

namespace mapkeep::place {

struct DescriptorParams {
  int rings = 20;       // radial bins from 0 to half_extent
  int sectors = 60;     // angular bins (6 degrees)
  int harmonics = 12;   // spectrum magnitudes kept per ring (0 = DC)
  int skip_rings = 1;   // innermost rings (robot body, few pixels) left out
};

struct PlaceDescriptor {
  std::vector<float> spectrum;  // rings x harmonics, L2-normalised (the compact descriptor)
  std::vector<uint8_t> polar;   // rings x sectors, 0..255 (for the heading)
  int rings = 0, sectors = 0, harmonics = 0;
  /// Bytes of the compact descriptor as stored (float32 spectrum).
  size_t CompactBytes() const { return spectrum.size() * sizeof(float); }
};

PlaceDescriptor ComputeDescriptor(const BevImage& image, const DescriptorParams& params = {});

/// Distance in [0, 2]: 1 - cosine similarity of the spectra (both L2-normalised).
float DescriptorDistance(const PlaceDescriptor& a, const PlaceDescriptor& b);

/// Heading of `query` relative to `reference` (radians, counter-clockwise): the sector shift
/// maximising the polar cross-correlation, refined by parabolic interpolation. If the robot
/// at the query has yaw psi in the reference's frame, returns psi. `score` (optional) gets the
/// normalised correlation at the best shift.
double RelativeYaw(const PlaceDescriptor& query, const PlaceDescriptor& reference,
                   float* score = nullptr);

/// Serialisation (little-endian, versioned) for storing a place database with a map version.
void AppendDescriptorBytes(const PlaceDescriptor& d, std::vector<uint8_t>& out);
/// Parses one descriptor at `offset` (advanced); false on malformed/truncated input.
bool ParseDescriptorBytes(const uint8_t* data, size_t size, size_t& offset, PlaceDescriptor& d);

}  // namespace mapkeep::place
