// The head around an exposed skull (`type: head` of a scene): the scalp with its fur, cut and
// retracted to an elliptical opening whose skin edge shows, the tissue (temporal muscles and
// fascia) that fills the opening around the vault, ears, eyes and whiskers.
// Frame: the skull's (origin at bregma, +x to the animal's right, +y rostral, +z dorsal), mm; a
// head is posed like the skull it surrounds. Labels: 0 everywhere (not a cranial feature).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>

#include "sim/mesh.hpp"

namespace twin::sim {

enum class Coat { kBlack, kAgouti, kWhite, kGrey };

// Parses "black", "agouti", "white", "grey"; false for any other word.
bool ParseCoat(const std::string& word, Coat* coat);

struct HeadParams {
  Coat coat = Coat::kBlack;
  Eigen::Vector2d opening_center_mm{0, -2.0};  // the opening's centre (skull frame x, y)
  Eigen::Vector2d opening_mm{5.5, 8.0};        // its semi-axes along x and y
  double skin_lift_mm = 0.6;   // the skin's top at the cut over the template vault's height
  double skin_edge_mm = 0.45;  // width of the cut skin's pale band
  double hair_length_mm = 2.4;
  double hair_angle_deg = 0;  // the coat's flow turned from caudal (+: towards +x)
  double hair_density = 1.0;  // strands relative to a full coat
  bool ears = true, eyes = true;
  int whiskers = 24;       // per side
  double texel_mm = 0.02;  // the baked texture's texel
  uint64_t seed = 0;
};

// The head's mesh with its baked texture (planar mapping over its (x, y) extent), the opening's
// floor (muscle and fascia, below the template vault's edge) and whiskers as thin ribbons.
// `fur_point` (when given): a point on the coat's surface 2.5 mm caudal of the cut on the midline.
TriangleMesh MakeHead(const HeadParams& p, Eigen::Vector3d* fur_point = nullptr);

}  // namespace twin::sim
