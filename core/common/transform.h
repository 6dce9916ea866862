#pragma once
// Rigid transforms. Convention: T_a_b maps points from frame b into frame a
// (p_a = T_a_b * p_b); compose as T_a_c = T_a_b * T_b_c.

#include <array>
#include <string>

#include <Eigen/Geometry>

#include "core/common/status.h"

namespace mapkeep {

using Isometry3d = Eigen::Isometry3d;

/// 16 numbers, row-major 4x4 (the session.json / report.json convention).
std::array<double, 16> ToRowMajor16(const Isometry3d& T);
/// Rejects non-finite entries, a last row other than [0 0 0 1], and non-rigid rotation parts
/// (|R^T R - I| > tol or det(R) < 0); `what` names the source in the error message.
Result<Isometry3d> FromRowMajor16(const double* m16, const std::string& what, double tol = 1e-3);
/// 12 numbers, row-major 3x4 (KITTI poses).
Result<Isometry3d> FromRowMajor12(const double* m12, const std::string& what, double tol = 1e-3);
std::array<double, 12> ToRowMajor12(const Isometry3d& T);
/// Projects the rotation part onto SO(3) (SVD), keeping the translation.
Isometry3d Orthonormalized(const Isometry3d& T);

/// x, y, z (m) and yaw (rad, about z), roll/pitch zero.
Isometry3d MakeTransform(double x, double y, double z, double yaw_rad, double pitch_rad = 0.0,
                         double roll_rad = 0.0);
double YawOf(const Isometry3d& T);

/// The axis-aligned box holding box `b` after T (its 8 corners transformed).
Eigen::AlignedBox3f TransformedBox(const Eigen::AlignedBox3f& b, const Isometry3d& T);

/// |t_a - t_b| in metres.
double TranslationError(const Isometry3d& a, const Isometry3d& b);
/// Angle of R_a^T R_b in degrees.
double RotationErrorDeg(const Isometry3d& a, const Isometry3d& b);

/// "[r00 r01 ... t2]" one-line, for messages.
std::string ToString(const Isometry3d& T);

}  // namespace mapkeep
