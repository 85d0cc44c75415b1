// The paper's registration methods as option presets.
#include "pipeline/registration/presets.hpp"

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"

namespace twin::pipeline {

RegistrationOptions RegistrationPreset(const std::string& name) {
  RegistrationOptions o;
  const bool cs = name == "R+Cs" || name == "R+Cs+Co", co = name == "R+Co" || name == "R+Cs+Co";
  if (!cs && !co && name != "R") {
    throw InputError(fmt::format("unknown method '{}': R, R+Cs, R+Co or R+Cs+Co", name));
  }
  // The skull's scales, given (not derived): Cloud A every 0.05 mm, about 23 mm across.
  o.model.descriptor = co ? Descriptor::kLabelContext : Descriptor::kFpfh;
  o.model.voxel_mm = 0.2;
  o.model.normal_radius_mm = 0.6;
  o.model.feature_radius_mm = 1.5;
  o.model.icp_voxel_mm = 0.1;
  o.model.icp_normal_radius_mm = 0.4;
  o.model.fpfh_colour_weight = 0;   // FPFH of the R methods: geometry alone (label colours)
  o.model.viewpoint = {0, 0, 1e6};  // dorsal, the skull's outside
  o.target_viewpoint = Eigen::Vector3d(0, 0, -1e6);  // the cameras' side of lm'
  o.ransac.inlier_mm = 0.3;
  o.icp_max_correspondence_mm = {0.8, 0.3, 0.15};
  o.roi_max_correspondence_mm = {0.3, 0.15};
  o.icp_geometric_scale_mm = 1;  // lambda 0.9 was chosen in mm
  o.min_fitness = 0.3;
  // Over the 105 frames the SGBM clouds' inlier RMSE is 0.07 to 0.09 mm at the 0.15 mm reach
  // (up to 0.61 of it; noise about as large as the reach): the gate at 0.7, below the 0.77 of
  // pairs spread evenly within the reach.
  o.max_rmse_fraction = 0.7;
  // Class-blind ICP (the any-class variant) slides along the vault: its starts converge up to
  // 0.3 mm apart. The second opinion looks for poses more than the first reach away.
  o.agreement_mm = 0.8;
  o.icp.colored = co;
  o.icp_classes = co ? ClassRule::kOn : ClassRule::kOff;
  o.constraint.enabled = cs;
  // The head holder: rostral up in the image and dorsal towards the cameras (lm_from_skull is a
  // half turn about x), within +-30 deg in the image and 20 deg of tilt.
  o.constraint.nominal = geom::RotationXyzDeg({180, 0, 0});
  o.constraint.max_twist_deg = 30;
  o.constraint.max_tilt_deg = 20;
  if (!co) {
    // Geometry alone on a smooth vault: FPFH needs a wide support and many draws to find any
    // consensus (measured: with 1.5 mm and 5000 draws it found none on the 3 frames tried).
    o.model.feature_radius_mm = 2.5;
    o.ransac.inlier_mm = 0.5;
    o.ransac.iterations = 50000;
  }
  return o;
}

}  // namespace twin::pipeline
