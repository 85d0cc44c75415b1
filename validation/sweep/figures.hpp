// The figures of a sweep cell: their names (the columns of results.csv), the rig's geometry
// measured from the exact cameras, and a flat name -> value record.
#pragma once

#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "sim/rig.hpp"

namespace twin::validation::sweep {

// Every figure a cell can give, in column order; names carry their unit.
const std::vector<std::string>& FigureNames();
// The figures measured by the clock (not reproducible run to run), kept apart.
const std::vector<std::string>& TimingNames();
bool IsFigure(const std::string& name);  // a figure or a timing
std::string FigureList();                // the names, comma separated, for messages

// A cell's figures; a NaN is written as null.
class Figures {
 public:
  void Set(const std::string& name, double value);  // throws std::logic_error for an unknown name
  nlohmann::json ToJson() const;

 private:
  std::map<std::string, double> values_;
};

// The rig from its exact cameras, at the convergence point (rig frame, mm).
struct RigGeometry {
  double baseline_mm = 0, half_angle_deg = 0, convergence_distance_mm = 0;
  double working_distance_mm = 0;  // perspective centre to the convergence point
  double magnification = 0;
  double fov_width_mm = 0, fov_height_mm = 0;  // the left image's extent in the convergence plane
  double pixel_mm = 0;                         // one pixel there
  double depth_per_px_mm = 0;  // depth for one pixel of disparity on the axis: 1 / |h_rho|
  // Largest |y_right - y_left| of the convergence plane's points seen at the left image's four
  // corners (the raw pair's vertical parallax, px).
  double corner_parallax_px = 0;
};
RigGeometry MeasureRig(const sim::StereoRig& rig);

}  // namespace twin::validation::sweep
