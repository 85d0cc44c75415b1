// Anatomical landmarks from 3D Slicer and plain files, in LPS millimetres (x to the patient's
// left, y posterior, z superior), the frame of the CT volumes they were placed on.
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <map>
#include <string>

namespace twin::sim {

enum class LandmarkSpace { kUnknown, kLps, kRas };

// Landmarks by id ("13"), converted to LPS mm. Formats by extension:
// - .mrk.json (Slicer markups): coordinateSystem "LPS"/"RAS", units mm; id = label; points whose
//   positionStatus is "missing" or "undefined" are not landmarks and are skipped.
// - .fcsv (Slicer fiducials): "# CoordinateSystem = LPS|RAS|0|1" (0 = RAS, 1 = LPS); id = the
//   label column, or the 1-based row when labels are empty.
// - .csv: x,y,z per row, with or without an x,y,z header; id = 1-based row; space from `space`,
//   else the file name (a token LPS or RAS, as in skull_LM_LPS.csv), else a "# LPS"/"# RAS" line.
// `space` fills in a space the file does not state; contradicting one it states is an error.
// Throws InputError naming the file for a missing file, malformed rows, non-finite values,
// duplicate ids, an unknown or unstated space, or no landmarks.
std::map<std::string, Eigen::Vector3d> ReadLandmarks(const std::filesystem::path& file,
                                                     LandmarkSpace space = LandmarkSpace::kUnknown);

}  // namespace twin::sim
