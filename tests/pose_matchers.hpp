// GoogleMock matcher for poses: EXPECT_THAT(estimate, PoseNear(truth, 0.2 /*deg*/, 0.02 /*mm*/)).
#pragma once

#include <gmock/gmock.h>

#include <Eigen/Geometry>
#include <ostream>

#include "pipeline/geometry/geometry.hpp"

namespace twin::testing {

MATCHER_P3(PoseNear, truth, tol_deg, tol_mm,
           ::testing::PrintToString(tol_deg) + " deg and " + ::testing::PrintToString(tol_mm) +
               " mm of the true pose") {
  const Eigen::Isometry3d est(arg);
  const geom::PoseError e = geom::PoseErrorOf(est, Eigen::Isometry3d(truth));
  *result_listener << "is " << e.r_deg << " deg and " << e.t_mm << " mm away";
  return e.r_deg <= tol_deg && e.t_mm <= tol_mm;
}

}  // namespace twin::testing
