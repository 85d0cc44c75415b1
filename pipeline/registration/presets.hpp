// The paper's four method combinations as RegistrationOptions presets, with the skull's scales.
#pragma once

#include <string>

#include "pipeline/registration/register.hpp"

namespace twin::pipeline {

// R (RANSAC + point-to-plane ICP), R+Cs (with the orientation constraint: rostral up and dorsal
// towards the cameras within 30 deg in the image and 20 deg of tilt), R+Co (with label colours:
// same-class correspondences and colored ICP), R+Cs+Co (both); lengths for a skull's Cloud A
// every 0.05 mm, about 23 mm across (mm). Throws InputError for another name.
RegistrationOptions RegistrationPreset(const std::string& name);

}  // namespace twin::pipeline
