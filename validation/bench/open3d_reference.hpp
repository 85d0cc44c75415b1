// Open3D's colored ICP as an optional reference for the benchmark (never used by the pipeline):
// built only when CMake finds Open3D (Debian's libopen3d-dev).
#pragma once

#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "pipeline/io/ply.hpp"

namespace twin::validation {

struct Open3dIcpResult {
  bool available = false;  // false: built without Open3D
  Eigen::Isometry3d target_from_source = Eigen::Isometry3d::Identity();
  double ms = 0, fitness = 0, inlier_rmse_mm = 0;
};

// RegistrationColoredICP, coarse to fine over `reaches_mm` as our ICP, `iterations` per stage,
// lambda_geometric as given; target normals by Open3D's EstimateNormals (radius, max 30).
Open3dIcpResult Open3dColoredIcp(const io::ColoredCloud& source, const io::ColoredCloud& target,
                                 const Eigen::Isometry3d& init,
                                 const std::vector<double>& reaches_mm, int iterations,
                                 double lambda_geometric, double normal_radius_mm,
                                 const Eigen::Vector3d& target_viewpoint);

}  // namespace twin::validation
