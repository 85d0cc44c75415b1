// Moved: the lm-to-camera map is calibration (pipeline/calibration/lm_to_camera.hpp).
#pragma once
#include "pipeline/calibration/lm_to_camera.hpp"
