#include "core/common/transform.h"

#include <cmath>
#include <cstdio>
#include <sstream>

#include <Eigen/SVD>

namespace mapkeep {

std::array<double, 16> ToRowMajor16(const Isometry3d& T) {
  std::array<double, 16> m{};
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) m[r * 4 + c] = T.matrix()(r, c);
  return m;
}

std::array<double, 12> ToRowMajor12(const Isometry3d& T) {
  std::array<double, 12> m{};
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) m[r * 4 + c] = T.matrix()(r, c);
  return m;
}

namespace {

Result<Isometry3d> CheckRigid(const Eigen::Matrix4d& M, const std::string& what, double tol) {
  if (!M.allFinite()) return Status::InvalidArgument(what + ": transform has NaN/Inf entries");
  const Eigen::Matrix3d R = M.topLeftCorner<3, 3>();
  const double ortho = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (ortho > tol || R.determinant() < 0) {
    char buf[160];
    std::snprintf(buf, sizeof(buf),
                  ": transform is not rigid (max |R^T R - I| = %.3g, det R = %.4f)", ortho,
                  R.determinant());
    return Status::InvalidArgument(what + buf);
  }
  Isometry3d T = Isometry3d::Identity();
  T.linear() = R;
  T.translation() = M.topRightCorner<3, 1>();
  return Orthonormalized(T);
}

}  // namespace

Result<Isometry3d> FromRowMajor16(const double* m16, const std::string& what, double tol) {
  Eigen::Matrix4d M;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) M(r, c) = m16[r * 4 + c];
  if (std::abs(M(3, 0)) > tol || std::abs(M(3, 1)) > tol || std::abs(M(3, 2)) > tol ||
      std::abs(M(3, 3) - 1.0) > tol)
    return Status::InvalidArgument(what + ": last row of the 4x4 transform is not [0 0 0 1]");
  return CheckRigid(M, what, tol);
}

Result<Isometry3d> FromRowMajor12(const double* m12, const std::string& what, double tol) {
  Eigen::Matrix4d M = Eigen::Matrix4d::Identity();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) M(r, c) = m12[r * 4 + c];
  return CheckRigid(M, what, tol);
}

Isometry3d Orthonormalized(const Isometry3d& T) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(T.linear(), Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d R = svd.matrixU() * svd.matrixV().transpose();
  if (R.determinant() < 0) {
    Eigen::Matrix3d U = svd.matrixU();
    U.col(2) *= -1;
    R = U * svd.matrixV().transpose();
  }
  Isometry3d out = Isometry3d::Identity();
  out.linear() = R;
  out.translation() = T.translation();
  return out;
}

Isometry3d MakeTransform(double x, double y, double z, double yaw_rad, double pitch_rad,
                         double roll_rad) {
  Isometry3d T = Isometry3d::Identity();
  T.linear() = (Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(pitch_rad, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(roll_rad, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = Eigen::Vector3d(x, y, z);
  return T;
}

double YawOf(const Isometry3d& T) { return std::atan2(T.linear()(1, 0), T.linear()(0, 0)); }

double TranslationError(const Isometry3d& a, const Isometry3d& b) {
  return (a.translation() - b.translation()).norm();
}

double RotationErrorDeg(const Isometry3d& a, const Isometry3d& b) {
  const Eigen::Matrix3d dR = a.linear().transpose() * b.linear();
  // atan2 form: accurate for small angles where acos((tr - 1) / 2) loses half the digits.
  const Eigen::Vector3d axis(dR(2, 1) - dR(1, 2), dR(0, 2) - dR(2, 0), dR(1, 0) - dR(0, 1));
  return std::atan2(0.5 * axis.norm(), 0.5 * (dR.trace() - 1.0)) * 180.0 / M_PI;
}

std::string ToString(const Isometry3d& T) {
  std::ostringstream os;
  os.precision(6);
  os << "[";
  const auto m = ToRowMajor12(T);
  for (int i = 0; i < 12; ++i) os << (i ? " " : "") << m[i];
  os << "]";
  return os.str();
}

Eigen::AlignedBox3f TransformedBox(const Eigen::AlignedBox3f& b, const Isometry3d& T) {
  Eigen::AlignedBox3f out;
  for (int k = 0; k < 8; ++k) {
    const Eigen::Vector3f corner = b.corner(static_cast<Eigen::AlignedBox3f::CornerType>(k));
    out.extend((T * corner.cast<double>()).cast<float>());
  }
  return out;
}

}  // namespace mapkeep
