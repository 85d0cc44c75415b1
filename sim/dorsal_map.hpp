// A real skull's dorsal vault, measured on its mesh: the surface a microscope above the skull
// sees, as a height map over (x, y) of the skull frame (bregma origin, +x right, +y rostral, +z
// dorsal; mm), with the bone thickness under it and the suture layout fitted to its landmarks.
#pragma once

#include <opencv2/core.hpp>

#include "sim/mesh.hpp"
#include "sim/skull.hpp"

namespace twin::sim {

struct DorsalMapOptions {
  double spacing_mm = 0.05;   // grid of the height map
  double min_normal_z = 0.5;  // steeper than 60 degrees from dorsal is no longer the vault
  // A height step between neighbouring cells larger than this many cells' width (a slope of 3,
  // steeper than any vault) ends the vault: it separates the zygomatic arches and the orbits.
  double max_step_cells = 3.0;
  double bridge_mm = 0.6;  // parts joined to the vault by a neck narrower than this are cut off
  // Gaps of the isosurface inside the vault up to this area are bridged (where the bone is
  // thinner than the CT resolves); larger ones stay outside.
  double max_gap_mm2 = 4.0;
  double seed_radius_mm = 1.0;    // the vault grows from an up-facing cell this near bregma
  double max_thickness_mm = 1.5;  // inner table searched this far along the inward normal
  // Throws InputError naming the field.
  void Check() const;
};

class DorsalMap final : public SkullSurface {
 public:
  // `mesh` is in the skull frame and outlives nothing: the map keeps its own rasters. `layout`
  // gives the sutures and labels. The vault is the dorsal region connected to bregma (the
  // origin) that faces up and has no steps, with small gaps bridged. Throws InputError when no
  // up-facing part of the mesh is near bregma.
  DorsalMap(const TriangleMesh& mesh, const SkullParams& layout, const DorsalMapOptions& o = {});

  bool Contains(double x, double y) const override;
  // Bilinear over the vault's cells; over bridged gaps, interpolated from their rims.
  double OuterHeight(double x, double y) const override;
  double Thickness(double x, double y) const override;  // nearest cell; NaN off the vault
  uint8_t Label(double x, double y) const override;
  Eigen::Vector2d ExtentMin() const override { return vault_min_; }
  Eigen::Vector2d ExtentMax() const override { return vault_max_; }

  // The first surface seen from above anywhere on the mesh (NaN: nothing), bilinear; the
  // outline of the whole skull seen from above is where it is finite.
  double TopHeight(double x, double y) const;
  const SkullModel& layout() const { return layout_; }
  // Rasters over the mesh's (x, y) bounding box: cell (r, c) at (x0 + c s, y0 + r s).
  const cv::Mat& top_height_mm() const { return top_; }      // CV_32F, NaN: no hit
  const cv::Mat& vault_mask() const { return vault_; }       // CV_8U, 255 on the vault
  const cv::Mat& outer_height_mm() const { return outer_; }  // top height, gaps bridged
  const cv::Mat& gap_mask() const { return filled_; }        // CV_8U, 255 on bridged gaps
  const cv::Mat& thickness_mm() const { return thick_; }     // CV_32F, NaN: off the vault / none
  Eigen::Vector2d origin_mm() const { return origin_; }
  double spacing_mm() const { return s_; }
  size_t vault_cells() const { return vault_cells_; }
  size_t thickness_cells() const { return thickness_cells_; }  // vault cells with a thickness
  size_t gap_cells() const { return filled_cells_; }           // bridged

 private:
  bool Cell(double x, double y, int* r, int* c) const;             // nearest cell, false outside
  double Sample(const cv::Mat& raster, double x, double y) const;  // bilinear, no blend over steps
  SkullModel layout_;
  double s_ = 0.05;
  Eigen::Vector2d origin_ = Eigen::Vector2d::Zero();
  cv::Mat top_, outer_, vault_, filled_, thick_;
  Eigen::Vector2d vault_min_ = Eigen::Vector2d::Zero(), vault_max_ = Eigen::Vector2d::Zero();
  size_t vault_cells_ = 0, thickness_cells_ = 0, filled_cells_ = 0;
};

}  // namespace twin::sim
