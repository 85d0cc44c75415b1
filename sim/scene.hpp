// A scene: the rig, the lights, the objects and how to render them, read strictly from YAML.
// Frame of every pose here: rig (DESIGN.md), millimetres; rotations are degrees in the file.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "sim/mesh.hpp"
#include "sim/rig.hpp"

namespace twin::sim {

// The most threads any command or scene may ask for (render.threads, --threads).
inline constexpr int kMaxThreads = 1024;

struct PointLight {
  Eigen::Vector3d position_in_rig_mm{0, 0, 0};
  Eigen::Vector3f color{1, 1, 1};
  // Irradiance relative to full scale at reference_distance_mm; falls off with 1/r^2.
  double intensity = 1.0;
  double reference_distance_mm = 500.0;
};

struct SkullSpecimen;  // sim/specimen.hpp

enum class ObjectKind { kMesh, kCheckerboard, kPlate, kDome, kSkull, kBox, kFlap, kDrill, kHead };

struct SceneObject {
  std::string name;  // poses.json key: cam_left_from_<name>
  ObjectKind kind = ObjectKind::kMesh;
  Eigen::Isometry3d rig_from_object = Eigen::Isometry3d::Identity();
  // z-stage: per-frame translation along the object's +z (towards the camera for a plate facing
  // it), mm. Empty: static. One entry per frame otherwise.
  std::vector<double> stage_heights_mm;
  // Motion through a sequence: offsets (rig frame, mm) at evenly spaced keyframes from the first
  // frame to the last, linearly interpolated and added to the translation. Empty: static.
  std::vector<Eigen::Vector3d> path_mm;
  TriangleMesh mesh;  // in the object frame
  // Checkerboard only (for tests and calibration): squares and inner corners in the object frame.
  int board_cols = 0, board_rows = 0;  // squares
  double board_square_mm = 0;
  std::map<std::string, Eigen::Vector3d> landmarks;  // object frame (skull: bregma, lambda)
  // Type skull: the specimen (its surface, landmarks, thickness); its mesh is `mesh` above.
  std::shared_ptr<const SkullSpecimen> specimen;
};

// Which Renderer MakeRenderer builds (sim/renderer.hpp) and, for OpenGL, its headless context.
enum class RenderBackend { kEmbree, kGl };
// EGL on Mesa's surfaceless platform (else, where it is missing, as kEglDevice), EGL on a device
// of EGL_EXT_platform_device (a vendor driver's GPU first, Mesa's software device last), or
// OSMesa.
enum class GlContext { kEgl, kEglDevice, kOsMesa };

struct RenderOptions {
  RenderBackend backend = RenderBackend::kEmbree;
  GlContext gl_context = GlContext::kEgl;
  // gl: the rasterised pinhole views' texels per output pixel along each axis (1..8).
  int gl_oversample = 2;
  int samples_per_pixel = 1;  // >1: stratified jitter inside the pixel (antialiasing, defocus)
  int threads = 0;            // 0: all cores, at most kMaxThreads; the images do not depend on it
  double ambient = 0.05;      // fraction of albedo lit by an ambient term
  bool shadows = false;       // shadow rays towards each light
  double exposure = 1.0;      // scales radiance before the sensor model
  // Per-channel gains (R, G, B) on the radiance before the sensor model: the camera's white
  // balance.
  Eigen::Vector3f white_balance{1, 1, 1};
  // Frames whose estimated peak memory (EstimatedRenderMemoryMb) exceeds this are refused when
  // the scene is read, before any output: MB; 0 means 80% of this machine's physical memory.
  double max_memory_mb = 0;
};

// The peak resident memory of rendering one stereo frame at the rig's output size, MB: a base
// (program, scene, Embree) plus the per-pixel buffers of both views, measured with the default
// scene at 960x540, 1920x1080 and 3840x2160 (356, 509 and 1028 MB: 83 bytes a pixel) and rounded
// up; OpenGL adds its oversampled id and depth targets.
double EstimatedRenderMemoryMb(const RigOptions& rig, const RenderOptions& render);
// The most a rendered frame folder takes on disk, bytes: 52 a pixel (the float TIFFs of depth,
// disparity, parallax and normals, the ground-truth cloud, both views' PNGs uncompressed; a frame
// of the default scene at 960x540 takes 25.0 MB, 48 a pixel) and 4 kB of JSON.
double RenderFrameBytes(const RigOptions& rig);

struct Scene {
  std::string source;  // file name, for messages
  uint64_t seed = 1;
  int frames = 1;  // sequence.frames, else the longest stage-height list; --frames overrides
  // sequence.fps: frames a second of a sequence, for the stamps of its bag (`bag`, `render
  // --bag`: 15 when not given); in run.json when given.
  std::optional<double> fps;
  double light_flicker = 0;  // relative RMS of a per-frame light intensity factor (seeded)
  RigOptions rig;
  RenderOptions render;
  std::vector<PointLight> lights;
  std::vector<SceneObject> objects;

  // rig_from_object at a frame, with the stage height and the motion applied.
  Eigen::Isometry3d RigFromObject(const SceneObject& o, int frame) const;
  // The lights' intensity factor of a frame: 1 + light_flicker * N(0, 1), keyed by seed and frame.
  double LightGain(int frame) const;
  // Warnings about input that was repaired (e.g. degenerate faces dropped), for the CLI to print.
  std::vector<std::string> warnings;
};

// Reads a scene file; `overrides` are "--set key.path=value" strings applied before reading.
// Relative paths inside the file are relative to the file's folder. Throws InputError.
Scene LoadScene(const std::filesystem::path& path, const std::vector<std::string>& overrides = {});

// The built-in default scene (scenes/default.yaml, compiled in).
Scene LoadDefaultScene(const std::vector<std::string>& overrides = {});
const char* DefaultSceneText();
// The built-in registration sequence (scenes/skull_sequence.yaml, compiled in).
Scene LoadSequenceScene(const std::vector<std::string>& overrides = {});
const char* SequenceSceneText();

// Parses scene text; `source` names it in messages and `base_dir` resolves relative paths.
Scene ParseScene(const std::string& text, const std::string& source,
                 const std::filesystem::path& base_dir, const std::vector<std::string>& overrides);

// What a scene says of its rig and exposure, read without building its objects (cheap: a sweep
// derives each cell's settings from it). The rig is checked; other keys are not.
struct SceneHead {
  RigOptions rig;
  double exposure = 1.0;
  bool has_offset = false;  // the file (or an override) gives offset_mm
};
SceneHead ParseSceneHead(const std::string& text, const std::string& source,
                         const std::vector<std::string>& overrides);

}  // namespace twin::sim
