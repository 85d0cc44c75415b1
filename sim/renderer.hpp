// The renderer interface and what a rendered frame holds. Frames: cam_left, cam_right
// (OpenCV), millimetres and pixels.
#pragma once

#include <Eigen/Geometry>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "sim/rig.hpp"
#include "sim/scene.hpp"

namespace twin::sim {

struct CameraImages {
  cv::Mat rgb;       // CV_8UC3, BGR in memory (cv::imwrite order)
  cv::Mat depth_mm;  // CV_32F, z of the surface point in this camera's frame; NaN: no hit
  cv::Mat labels;    // CV_8U class ids, nearest (never blended); 0 where nothing was hit
  cv::Mat normals;   // CV_32FC3 unit normal (x, y, z) in this camera's frame; NaN: no hit
};

struct Frame {
  int index = 0;
  CameraImages camera[2];  // indexed by Side
  // For each left pixel whose surface point is visible in the right camera, from the exact
  // projections of that point: x_left - x_right and y_right - y_left (px). NaN otherwise.
  cv::Mat disparity_left;                               // CV_32F
  cv::Mat vparallax_left;                               // CV_32F
  std::vector<Eigen::Isometry3d> cam_left_from_object;  // one per scene object, scene order

  const CameraImages& left() const { return camera[0]; }
  const CameraImages& right() const { return camera[1]; }
};

class Renderer {
 public:
  virtual ~Renderer() = default;
  // Renders frame `index` of the scene (stage heights and noise depend on it) into `frame`,
  // reusing its buffers when their sizes already fit.
  virtual void Render(int index, Frame* frame) = 0;
  Frame Render(int index) {
    Frame f;
    Render(index, &f);
    return f;
  }
  // The bench's floor: casts exactly the primary rays of one stereo pair at 1 sample per pixel
  // and does nothing with the hits. Returns the number of hits (so the loop is not elided).
  virtual size_t TraceRawPrimaryRays(int index) = 0;
  // The same floor with the rays as one stream of separate arrays (Embree's rtcIntersectNp, the
  // layout Render traces); std::nullopt for a backend that casts no rays.
  virtual std::optional<size_t> TraceRawPrimaryRaysSoa(int index) {
    (void)index;
    return std::nullopt;
  }
  virtual const StereoRig& rig() const = 0;
};

// The default renderer: Embree ray casting through the exact distorted camera model.
std::unique_ptr<Renderer> MakeEmbreeRenderer(const Scene& scene);

// OpenGL 3.3 core in a headless context (scene.render.gl_context: EGL on Mesa's surfaceless
// platform, or OSMesa) rasterises each camera as an oversampled undistorted pinhole view of object
// and face ids; every pixel's exact ray (the same camera model and sample rays as Embree's) is
// then intersected in double precision with the face found there, and shaded like Embree's.
// Refuses (InputError) defocus and render.shadows; throws std::runtime_error when no context can
// be made.
std::unique_ptr<Renderer> MakeGlRenderer(const Scene& scene);

// The renderer that scene.render.backend names.
std::unique_ptr<Renderer> MakeRenderer(const Scene& scene);

}  // namespace twin::sim
