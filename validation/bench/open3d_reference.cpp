#include "validation/bench/open3d_reference.hpp"

#ifdef TWIN_HAVE_OPEN3D
#include <open3d/geometry/KDTreeSearchParam.h>
#include <open3d/geometry/PointCloud.h>
#include <open3d/pipelines/registration/ColoredICP.h>
#include <open3d/pipelines/registration/Registration.h>
#endif

#include <chrono>

namespace twin::validation {

#ifdef TWIN_HAVE_OPEN3D
namespace {
std::shared_ptr<open3d::geometry::PointCloud> ToOpen3d(const io::ColoredCloud& c) {
  auto pc = std::make_shared<open3d::geometry::PointCloud>();
  pc->points_.reserve(c.points_mm.size());
  pc->colors_.reserve(c.points_mm.size());
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    pc->points_.push_back(c.points_mm[i].cast<double>());
    pc->colors_.push_back(c.rgb[i].cast<double>() / 255.0);
  }
  return pc;
}
}  // namespace

Open3dIcpResult Open3dColoredIcp(const io::ColoredCloud& source, const io::ColoredCloud& target,
                                 const Eigen::Isometry3d& init,
                                 const std::vector<double>& reaches_mm, int iterations,
                                 double lambda_geometric, double normal_radius_mm,
                                 const Eigen::Vector3d& target_viewpoint) {
  namespace reg = open3d::pipelines::registration;
  const auto src = ToOpen3d(source);
  const auto tgt = ToOpen3d(target);
  Open3dIcpResult r;
  r.available = true;
  // Target normals are prepared outside the timing, as our IcpTarget is; Open3D's colour
  // gradients and tree are rebuilt inside every RegistrationColoredICP call (2x the reach, 30
  // neighbours), so they are timed.
  tgt->EstimateNormals(open3d::geometry::KDTreeSearchParamHybrid(normal_radius_mm, 30));
  tgt->OrientNormalsTowardsCameraLocation(target_viewpoint);
  const auto t1 = std::chrono::steady_clock::now();
  Eigen::Matrix4d t = init.matrix();
  reg::RegistrationResult res;
  for (double reach : reaches_mm) {
    res = reg::RegistrationColoredICP(*src, *tgt, reach, t,
                                      reg::TransformationEstimationForColoredICP(lambda_geometric),
                                      reg::ICPConvergenceCriteria(1e-6, 1e-6, iterations));
    t = res.transformation_;
  }
  const auto t2 = std::chrono::steady_clock::now();
  r.ms = std::chrono::duration<double, std::milli>(t2 - t1).count();
  r.target_from_source.matrix() = t;
  r.fitness = res.fitness_;
  r.inlier_rmse_mm = res.inlier_rmse_;
  return r;
}
#else
Open3dIcpResult Open3dColoredIcp(const io::ColoredCloud&, const io::ColoredCloud&,
                                 const Eigen::Isometry3d&, const std::vector<double>&, int, double,
                                 double, const Eigen::Vector3d&) {
  return {};
}
#endif

}  // namespace twin::validation
