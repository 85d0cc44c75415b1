#include "sim/camera.hpp"

#include <Eigen/LU>
#include <cmath>

namespace twin::sim {

Eigen::Matrix3d Intrinsics::K() const {
  Eigen::Matrix3d k;
  k << fx_px, 0, cx_px, 0, fy_px, cy_px, 0, 0, 1;
  return k;
}

Eigen::Vector2d Distort(const Distortion& d, const Eigen::Vector2d& u) {
  const double x = u.x(), y = u.y();
  const double r2 = x * x + y * y;
  const double radial = 1 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
  return {x * radial + 2 * d.p1 * x * y + d.p2 * (r2 + 2 * x * x),
          y * radial + d.p1 * (r2 + 2 * y * y) + 2 * d.p2 * x * y};
}

bool Undistort(const Distortion& d, const Eigen::Vector2d& target, Eigen::Vector2d* out) {
  if (d.IsZero()) {
    *out = target;
    return true;
  }
  Eigen::Vector2d u = target;
  for (int it = 0; it < 50; ++it) {
    const double x = u.x(), y = u.y();
    const double r2 = x * x + y * y;
    const double radial = 1 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
    const double dradial = d.k1 + r2 * (2 * d.k2 + 3 * d.k3 * r2);  // d radial / d r2
    const Eigen::Vector2d f = Distort(d, u) - target;
    if (f.norm() < 1e-14) {
      *out = u;
      return true;
    }
    Eigen::Matrix2d j;
    j(0, 0) = radial + 2 * x * x * dradial + 2 * d.p1 * y + 6 * d.p2 * x;
    j(0, 1) = 2 * x * y * dradial + 2 * d.p1 * x + 2 * d.p2 * y;
    j(1, 0) = 2 * x * y * dradial + 2 * d.p1 * x + 2 * d.p2 * y;
    j(1, 1) = radial + 2 * y * y * dradial + 6 * d.p1 * y + 2 * d.p2 * x;
    const double det = j.determinant();
    if (!std::isfinite(det) || std::abs(det) < 1e-12) return false;
    u -= j.inverse() * f;
    if (!u.allFinite() || u.norm() > 10) return false;
  }
  // Converged to machine precision but not under the threshold: accept a tiny residual.
  if ((Distort(d, u) - target).norm() < 1e-11) {
    *out = u;
    return true;
  }
  return false;
}

bool ProjectToPixel(const Intrinsics& in, const Eigen::Vector3d& p, Eigen::Vector2d* px) {
  if (!(p.z() > 0)) return false;
  const Eigen::Vector2d xd = Distort(in.distortion, {p.x() / p.z(), p.y() / p.z()});
  *px = {in.fx_px * xd.x() + in.cx_px, in.fy_px * xd.y() + in.cy_px};
  return true;
}

bool PixelToRay(const Intrinsics& in, const Eigen::Vector2d& px, Eigen::Vector3d* dir) {
  const Eigen::Vector2d xd{(px.x() - in.cx_px) / in.fx_px, (px.y() - in.cy_px) / in.fy_px};
  Eigen::Vector2d xu;
  if (!Undistort(in.distortion, xd, &xu)) return false;
  *dir = {xu.x(), xu.y(), 1.0};
  return true;
}

}  // namespace twin::sim
