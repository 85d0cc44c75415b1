// Calibration files: OpenCV FileStorage YAML with a `model` key ("linear" or "pinhole"), written
// atomically. Readers throw InputError naming the file and the missing or malformed field.
#pragma once

#include <filesystem>
#include <string>

#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/stereo/linear_model.hpp"

namespace twin::pipeline {

// Model "linear": P_rho, principal point, h_rho, d_e, image size, compensation and vertical
// parallax maps. The read model is Check()ed.
void WriteLinearModel(const std::filesystem::path& path, const LinearModel& m);
LinearModel ReadLinearModel(const std::filesystem::path& path);

// Model "pinhole": K1 D1 K2 D2 R T R1 R2 P1 P2 Q rms, image size.
void WritePinholeStereo(const std::filesystem::path& path, const PinholeStereo& s);
PinholeStereo ReadPinholeStereo(const std::filesystem::path& path);

// Which model a calibration file holds: "linear" or "pinhole" (files of other tools with
// OpenCV's stereo names count as pinhole); throws InputError otherwise.
std::string CalibrationKind(const std::filesystem::path& path);

}  // namespace twin::pipeline
