#include "sim/dataset.hpp"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <set>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/params.hpp"
#include "sim/random.hpp"

namespace twin::sim {
namespace fs = std::filesystem;
namespace {

Range ReadRange(const Params& p, const std::string& key, const Range& def, double lo, double hi) {
  const std::vector<double> v = p.GetDoubles(key, {def.lo, def.hi}, 2);
  p.CheckRange(key, v[0], lo, hi);
  p.CheckRange(key, v[1], lo, hi);
  if (v[0] > v[1]) p.Fail(key, fmt::format("must be [low, high], got [{}, {}]", v[0], v[1]));
  return {v[0], v[1]};
}

DatasetSplit ReadSplit(const Params& p) {
  DatasetSplit s;
  const std::vector<double> seeds = p.GetDoubles("seeds", {}, 2);
  if (seeds.empty()) p.Fail("seeds", "is required: [first, end) of the procedural seeds");
  for (double v : seeds) p.CheckRange("seeds", v, 0, 2147483647);
  if (seeds[0] != std::floor(seeds[0]) || seeds[1] != std::floor(seeds[1]) || seeds[0] >= seeds[1])
    p.Fail("seeds", "must be two integers [first, end) with first < end");
  s.seed_lo = static_cast<int64_t>(seeds[0]);
  s.seed_hi = static_cast<int64_t>(seeds[1]);
  s.strains = p.GetStrings("strains");
  return s;
}

YAML::Node Seq(std::initializer_list<double> v) {
  YAML::Node n(YAML::NodeType::Sequence);
  for (double x : v) n.push_back(x);
  n.SetStyle(YAML::EmitterStyle::Flow);
  return n;
}

// A pose's translation and rotation as written (zeros where absent).
std::pair<std::vector<double>, std::vector<double>> PoseVectors(const YAML::Node& pose) {
  auto read = [&](const char* key) {
    return pose[key] ? pose[key].as<std::vector<double>>() : std::vector<double>{0, 0, 0};
  };
  return {read("translation_mm"), read("rotation_deg")};
}

// The draws of one sample: one stream per sample, so that any shard draws it alike.
struct SampleDraws {
  const DatasetConfig& c;
  int index;
  // Draw k of this sample.
  double operator()(uint64_t k) const {
    return ToUnit(HashKey(c.seed, static_cast<uint64_t>(index), Stream::kDataset, k, 0));
  }
  double Sym(uint64_t k, double half) const { return (2 * (*this)(k)-1) * half; }
};

// Lights and camera.
void DrawLightsAndCamera(const DatasetConfig& c, const SampleDraws& u, YAML::Node& doc,
                         DatasetSample* s) {
  const double light = c.light_intensity.At(u(10));
  if (doc["lights"] && doc["lights"].IsSequence()) {
    for (YAML::Node l : doc["lights"]) {
      const double i = l["intensity"] ? l["intensity"].as<double>() : 1.0;
      l["intensity"] = i * light;
    }
  }
  YAML::Node render = doc["render"];
  render["ambient"] = c.ambient.At(u(11));
  render["exposure"] = c.exposure.At(u(12));
  render["white_balance"] = Seq({c.white_balance.At(u(13)), 1.0, c.white_balance.At(u(14))});
  YAML::Node rig = doc["rig"];
  rig["lens"]["f_number"] = c.f_number.At(u(15));
  rig["noise"]["read_noise_e"] = c.read_noise_e.At(u(16));
  if (c.pixel_um.hi > 0) {
    // Magnification for the pixel size drawn, the focal length that keeps the working distance.
    YAML::Node lens = rig["lens"], sensor = rig["sensor"];
    const double f = lens["focal_length_mm"] ? lens["focal_length_mm"].as<double>() : 75.0;
    const double m = lens["magnification"] ? lens["magnification"].as<double>() : 0.175;
    const double pitch = sensor["pixel_pitch_um"] ? sensor["pixel_pitch_um"].as<double>() : 6.7313;
    const double binning = sensor["binning"] ? sensor["binning"].as<double>() : 2;
    const double working = f * (1 + 1 / m);
    const double px = std::exp(std::log(c.pixel_um.lo) +
                               (std::log(c.pixel_um.hi) - std::log(c.pixel_um.lo)) * u(18));
    const double m2 = pitch * binning / px;
    lens["magnification"] = m2;
    lens["focal_length_mm"] = working * m2 / (1 + m2);
  }
  s->blur_px = c.blur_px.At(u(19));
  const bool defocus = u(17) < c.defocus_probability;
  rig["defocus"]["enabled"] = defocus;
  render["samples_per_pixel"] = defocus ? 4 : 1;
}

// The skull replaced by the sample's specimen, its look drawn and its pose shifted; returns the
// pose's z.
double DrawSkull(const DatasetConfig& c, const SampleDraws& u, const DatasetSample& s,
                 const std::function<fs::path(const std::string&)>& strain_folder, YAML::Node& o) {
  for (const char* k : {"seed", "ct", "mesh", "folder"}) o.remove(k);
  if (s.strain.empty()) {
    o["seed"] = s.procedural_seed;
  } else {
    o["folder"] = fs::absolute(strain_folder(s.strain)).string();
  }
  YAML::Node look = o["appearance"];
  look["pinkness"] = c.pinkness.At(u(20));
  look["mottle"] = c.mottle.At(u(21));
  look["suture_contrast"] = c.suture_contrast.At(u(22));
  look["suture_half_width_mm"] = c.suture_half_width_mm.At(u(23));
  look["vessels"] = static_cast<int>(std::lround(c.vessels.At(u(24))));
  look["blood_spots"] = static_cast<int>(std::lround(c.blood_spots.At(u(25))));
  look["texture_seed"] = static_cast<int>(s.scene_seed & 0x7fffffff);
  look["translucency"] = c.translucency.At(u(60));
  look["parietal_pallor"] = c.parietal_pallor.At(u(65));
  look["brain_vessels"] = static_cast<int>(std::lround(c.brain_vessels.At(u(61))));
  look["suture_blood"] = c.suture_blood.At(u(62));
  look["dry_patches"] = c.dry_patches.At(u(63));
  look["blood_pools"] = static_cast<int>(std::lround(c.blood_pools.At(u(64))));
  o["material"]["specular"] = c.specular.At(u(26));
  o["material"]["shininess"] = c.shininess.At(u(27));
  YAML::Node pose = o["pose"];
  auto [t, r] = PoseVectors(pose);
  if (t.size() != 3 || r.size() != 3)
    throw InputError(c.base_scene.string() + ": the skull's pose needs 3-vectors");
  for (int i = 0; i < 3; ++i) {
    t[i] += u.Sym(30 + i, c.shift_mm[i]);
    r[i] += u.Sym(33 + i, c.rotation_deg[i]);
  }
  pose["translation_mm"] = Seq({t[0], t[1], t[2]});
  pose["rotation_deg"] = Seq({r[0], r[1], r[2]});
  return t[2];
}

void DrawFlap(const DatasetConfig& c, const SampleDraws& u, const std::string& name,
              YAML::Node& o) {
  const double side = name == "flap_left" ? -1 : 1;
  YAML::Node pose = o["pose"];
  std::vector<double> t = pose["translation_mm"].as<std::vector<double>>();
  t[0] = side * c.flap_x_mm.At(u(side < 0 ? 40 : 41));
  pose["translation_mm"] = Seq({t[0], t[1], t[2]});
  YAML::Node m = o["material"];
  m["texture"] = "skin";
  m["hair_side"] = static_cast<int>(side);  // hair on the edge away from the midline
  m["hair_angle_deg"] = u.Sym(side < 0 ? 42 : 43, 40.0) + (side < 0 ? 180 : 0);
}

void DrawHead(const DatasetConfig& c, const SampleDraws& u, const DatasetSample& s, YAML::Node& o) {
  const char* coats[4] = {"black", "agouti", "white", "grey"};
  const double sum = c.coat_weights[0] + c.coat_weights[1] + c.coat_weights[2] + c.coat_weights[3];
  double pick = u(70) * sum;
  int coat = 0;
  while (coat < 3 && pick >= c.coat_weights[coat]) pick -= c.coat_weights[coat++];
  o["coat"] = coats[coat];
  o["opening_mm"] = Seq({c.opening_x_mm.At(u(71)), c.opening_y_mm.At(u(72))});
  o["opening_center_mm"] = Seq({0.0, c.opening_center_y_mm.At(u(73))});
  o["hair_angle_deg"] = c.hair_angle_deg.At(u(74));
  o["hair_length_mm"] = c.hair_length_mm.At(u(75));
  o["skin_edge_mm"] = c.skin_edge_mm.At(u(76));
  o["whiskers"] = static_cast<int>(std::lround(c.whiskers.At(u(77))));
  o["seed"] = static_cast<int>((s.scene_seed >> 3) & 0x7fffffff) | 1;
}

// The head goes where the skull went; then the field turns in the image's plane about the
// rig's z through the skull: extrinsic rotations end with z, so adding to the z angle turns
// the object about the rig's z. Last, the drill's height below the skull.
void PlaceField(const DatasetConfig& c, const SampleDraws& u, double skull_z, YAML::Node& kept) {
  YAML::Node skull_pose;
  for (YAML::Node o : kept) {
    if (o["name"] && o["name"].as<std::string>() == "skull") skull_pose = YAML::Clone(o["pose"]);
  }
  for (YAML::Node o : kept) {
    if (o["name"] && o["name"].as<std::string>() == "head") o["pose"] = YAML::Clone(skull_pose);
  }
  const double turn = c.in_plane_deg.At(u(84));
  if (turn != 0) {
    const std::vector<double> centre = skull_pose["translation_mm"].as<std::vector<double>>();
    const double a = turn * std::numbers::pi / 180, ca = std::cos(a), sa = std::sin(a);
    for (YAML::Node o : kept) {
      YAML::Node pose = o["pose"];
      auto [t, r] = PoseVectors(pose);
      if (t.size() != 3 || r.size() != 3)
        throw InputError(c.base_scene.string() + ": every pose needs 3-vectors");
      const double dx = t[0] - centre[0], dy = t[1] - centre[1];
      t[0] = centre[0] + ca * dx - sa * dy;
      t[1] = centre[1] + sa * dx + ca * dy;
      r[2] += turn;
      pose["translation_mm"] = Seq({t[0], t[1], t[2]});
      pose["rotation_deg"] = Seq({r[0], r[1], r[2]});
    }
  }
  for (YAML::Node o : kept) {
    if (o["name"] && o["name"].as<std::string>() == "drill") {
      std::vector<double> t = o["pose"]["translation_mm"].as<std::vector<double>>();
      t[2] = skull_z - c.drill_height_mm.At(u(53));  // the rig's z grows away from the cameras
      o["pose"]["translation_mm"] = Seq({t[0], t[1], t[2]});
    }
  }
}

}  // namespace

std::pair<int, int> DatasetImageSize(const DatasetConfig& c) {
  const RigOptions defaults;
  int w = defaults.sensor.width_px, h = defaults.sensor.height_px,
      binning = defaults.sensor.binning;
  try {
    const YAML::Node sensor = YAML::LoadFile(c.base_scene.string())["rig"]["sensor"];
    if (sensor) {
      if (sensor["width_px"]) w = sensor["width_px"].as<int>();
      if (sensor["height_px"]) h = sensor["height_px"].as<int>();
      if (sensor["binning"]) binning = sensor["binning"].as<int>();
    }
  } catch (const YAML::Exception& e) {
    throw InputError(fmt::format("{}: {}", c.base_scene.string(), e.what()));
  }
  binning = std::max(binning, 1);
  return {w / binning, h / binning};
}

DatasetConfig LoadDatasetConfig(const fs::path& path) {
  if (!io::IsFile(path))
    throw InputError(fmt::format("dataset config '{}' does not exist", path.string()));
  const YAML::Node doc = ParseYaml(io::ReadFile(path), path.string());
  const Params p(doc, path.string());
  const fs::path base = path.parent_path();
  auto resolve = [&](const Params& q, const std::string& key) {
    fs::path f = q.RequireString(key);
    return f.is_relative() ? base / f : f;
  };
  DatasetConfig c;
  c.source = path.string();
  const int seed = p.GetInt("seed", 1);
  p.CheckRange("seed", seed, 0, 2147483647);
  c.seed = static_cast<uint64_t>(seed);
  c.base_scene = resolve(p, "base_scene");
  if (!io::IsFile(c.base_scene))
    p.Fail("base_scene", fmt::format("names '{}', which does not exist", c.base_scene.string()));
  c.view = p.GetString("view", c.view);
  if (c.view != "left" && c.view != "right" && c.view != "both")
    p.Fail("view", "must be left, right or both; got '" + c.view + "'");
  c.image_format = p.GetString("image_format", c.image_format);
  if (c.image_format != "png" && c.image_format != "jpeg")
    p.Fail("image_format", "must be png or jpeg; got '" + c.image_format + "'");
  c.test_fraction = p.GetDouble("test_fraction", c.test_fraction);
  p.CheckRange("test_fraction", c.test_fraction, 0, 1);

  const Params sp = p.Child("specimens");
  c.ct_fraction = sp.GetDouble("ct_fraction", c.ct_fraction);
  sp.CheckRange("ct_fraction", c.ct_fraction, 0, 1);
  if (sp.Has("ct_dir")) c.ct_dir = resolve(sp, "ct_dir");
  c.bregma_id = sp.GetString("bregma", c.bregma_id);
  c.lambda_id = sp.GetString("lambda", c.lambda_id);
  c.train = ReadSplit(sp.Child("train"));
  c.test = ReadSplit(sp.Child("test"));
  // The test split is for specimens the network never saw.
  if (c.train.seed_lo < c.test.seed_hi && c.test.seed_lo < c.train.seed_hi)
    sp.Fail("test.seeds", "overlaps train.seeds: test specimens must be unseen in training");
  for (const std::string& s : c.test.strains) {
    if (std::find(c.train.strains.begin(), c.train.strains.end(), s) != c.train.strains.end())
      sp.Fail("test.strains", "'" + s + "' is in train.strains too");
  }
  for (const DatasetSplit* split : {&c.train, &c.test}) {
    for (const std::string& s : split->strains) {
      if (c.ct_dir.empty()) sp.Fail("ct_dir", "is required when a split names strains");
      for (const char* ext : {".nii.gz", ".mrk.json"}) {
        const fs::path f = c.ct_dir / (s + ext);
        if (!io::IsFile(f))
          sp.Fail("ct_dir", fmt::format("has no '{}' for strain '{}'", f.string(), s));
      }
    }
  }

  const Params pose = p.Child("pose");
  const std::vector<double> shift = pose.GetDoubles("shift_mm", {1.5, 1.5, 1.0}, 3);
  const std::vector<double> rot = pose.GetDoubles("rotation_deg", {6, 6, 25}, 3);
  for (int i = 0; i < 3; ++i) {
    pose.CheckRange("shift_mm", shift[i], 0, 20);
    pose.CheckRange("rotation_deg", rot[i], 0, 180);
    c.shift_mm[i] = shift[i];
    c.rotation_deg[i] = rot[i];
  }
  const Params bone = p.Child("bone");
  c.pinkness = ReadRange(bone, "pinkness", c.pinkness, 0, 1);
  c.mottle = ReadRange(bone, "mottle", c.mottle, 0, 1);
  c.suture_contrast = ReadRange(bone, "suture_contrast", c.suture_contrast, 0, 1);
  c.suture_half_width_mm = ReadRange(bone, "suture_half_width_mm", c.suture_half_width_mm, 0.01, 1);
  c.vessels = ReadRange(bone, "vessels", c.vessels, 0, 100);
  c.blood_spots = ReadRange(bone, "blood_spots", c.blood_spots, 0, 100);
  c.translucency = ReadRange(bone, "translucency", c.translucency, 0, 1);
  c.parietal_pallor = ReadRange(bone, "parietal_pallor", c.parietal_pallor, 0, 1);
  c.brain_vessels = ReadRange(bone, "brain_vessels", c.brain_vessels, 0, 100);
  c.suture_blood = ReadRange(bone, "suture_blood", c.suture_blood, 0, 1);
  c.dry_patches = ReadRange(bone, "dry_patches", c.dry_patches, 0, 1);
  c.blood_pools = ReadRange(bone, "blood_pools", c.blood_pools, 0, 100);
  c.specular = ReadRange(bone, "specular", c.specular, 0, 10);
  c.shininess = ReadRange(bone, "shininess", c.shininess, 1, 1e5);
  const Params field = p.Child("field");
  c.flap_x_mm = ReadRange(field, "flap_x_mm", c.flap_x_mm, 0, 50);
  c.drill_probability = field.GetDouble("drill_probability", c.drill_probability);
  field.CheckRange("drill_probability", c.drill_probability, 0, 1);
  c.drill_x_mm = ReadRange(field, "drill_x_mm", c.drill_x_mm, -50, 50);
  c.drill_y_mm = ReadRange(field, "drill_y_mm", c.drill_y_mm, -50, 50);
  c.drill_height_mm = ReadRange(field, "drill_height_mm", c.drill_height_mm, 0, 50);
  c.in_plane_deg = ReadRange(field, "in_plane_deg", c.in_plane_deg, -180, 180);
  c.holder_probability = field.GetDouble("holder_probability", c.holder_probability);
  field.CheckRange("holder_probability", c.holder_probability, 0, 1);
  c.background = ReadRange(field, "background", c.background, 0, 1);
  const Params head = field.Child("head");
  const std::vector<double> coats = head.GetDoubles(
      "coats", {c.coat_weights[0], c.coat_weights[1], c.coat_weights[2], c.coat_weights[3]}, 4);
  double coat_sum = 0;
  for (int i = 0; i < 4; ++i) {
    head.CheckRange("coats", coats[i], 0, 1e6);
    c.coat_weights[i] = coats[i];
    coat_sum += coats[i];
  }
  if (!(coat_sum > 0)) head.Fail("coats", "needs a weight above 0 (black, agouti, white, grey)");
  c.opening_x_mm = ReadRange(head, "opening_x_mm", c.opening_x_mm, 1, 15);
  c.opening_y_mm = ReadRange(head, "opening_y_mm", c.opening_y_mm, 1, 15);
  c.opening_center_y_mm = ReadRange(head, "opening_center_y_mm", c.opening_center_y_mm, -10, 10);
  c.hair_angle_deg = ReadRange(head, "hair_angle_deg", c.hair_angle_deg, -180, 180);
  c.hair_length_mm = ReadRange(head, "hair_length_mm", c.hair_length_mm, 0.1, 10);
  c.skin_edge_mm = ReadRange(head, "skin_edge_mm", c.skin_edge_mm, 0, 3);
  c.whiskers = ReadRange(head, "whiskers", c.whiskers, 0, 200);
  const Params cam = p.Child("camera");
  c.light_intensity = ReadRange(cam, "light_intensity", c.light_intensity, 0, 100);
  c.ambient = ReadRange(cam, "ambient", c.ambient, 0, 1);
  c.exposure = ReadRange(cam, "exposure", c.exposure, 0, 100);
  c.white_balance = ReadRange(cam, "white_balance", c.white_balance, 0, 10);
  c.f_number = ReadRange(cam, "f_number", c.f_number, 0.5, 64);
  c.read_noise_e = ReadRange(cam, "read_noise_e", c.read_noise_e, 0, 1e4);
  c.jpeg_quality = ReadRange(cam, "jpeg_quality", c.jpeg_quality, 1, 100);
  c.defocus_probability = cam.GetDouble("defocus_probability", c.defocus_probability);
  cam.CheckRange("defocus_probability", c.defocus_probability, 0, 1);
  if (cam.Has("pixel_um")) c.pixel_um = ReadRange(cam, "pixel_um", c.pixel_um, 1, 1000);
  c.blur_px = ReadRange(cam, "blur_px", c.blur_px, 0, 20);
  p.CheckAllKeysUsed();
  return c;
}

bool IsTestSample(const DatasetConfig& c, int index) {
  if (index < 0) throw InputError(fmt::format("dataset sample index must be >= 0, got {}", index));
  return ToUnit(HashKey(c.seed, static_cast<uint64_t>(index), Stream::kDataset, 0, 0)) <
         c.test_fraction;
}

DatasetSample DrawDatasetSample(const DatasetConfig& c, int index,
                                const std::function<fs::path(const std::string&)>& strain_folder) {
  if (index < 0) throw InputError(fmt::format("dataset sample index must be >= 0, got {}", index));
  const SampleDraws u{c, index};
  DatasetSample s;
  s.index = index;
  s.test = IsTestSample(c, index);
  const DatasetSplit& split = s.test ? c.test : c.train;
  if (!split.strains.empty() && u(1) < c.ct_fraction) {
    const auto i =
        std::min(static_cast<size_t>(u(2) * split.strains.size()), split.strains.size() - 1);
    s.strain = split.strains[i];
    s.specimen = s.strain;
  } else {
    const auto span = static_cast<double>(split.seed_hi - split.seed_lo);
    s.procedural_seed = static_cast<int>(
        std::min(split.seed_lo + static_cast<int64_t>(u(3) * span), split.seed_hi - 1));
    s.specimen = fmt::format("procedural seed {}", s.procedural_seed);
  }
  s.scene_seed = HashKey(c.seed, static_cast<uint64_t>(index), Stream::kDataset, 4, 0) >> 33;
  s.jpeg_quality = static_cast<int>(std::lround(c.jpeg_quality.At(u(5))));

  YAML::Node doc = ParseYaml(io::ReadFile(c.base_scene), c.base_scene.string());
  if (!doc.IsMap()) throw InputError(c.base_scene.string() + ": not a scene (a YAML map)");
  doc["seed"] = s.scene_seed;
  doc.remove("sequence");
  DrawLightsAndCamera(c, u, doc, &s);

  // Objects: the skull replaced and posed, the flaps placed and haired, the drill placed.
  YAML::Node objects = doc["objects"];
  if (!objects || !objects.IsSequence())
    throw InputError(c.base_scene.string() + ": needs a list of objects");
  YAML::Node kept(YAML::NodeType::Sequence);
  bool has_skull = false;
  double skull_z = 0;
  for (YAML::Node o : objects) {
    const std::string name = o["name"] ? o["name"].as<std::string>() : "";
    if (name == "skull") {
      has_skull = true;
      skull_z = DrawSkull(c, u, s, strain_folder, o);
    } else if (name == "flap_left" || name == "flap_right") {
      DrawFlap(c, u, name, o);
    } else if (name == "head") {
      DrawHead(c, u, s, o);
    } else if (name == "ear_bar_left" || name == "ear_bar_right" || name == "nose_clamp") {
      if (u(80) >= c.holder_probability) continue;
    } else if (name == "plate" && c.background.hi > 0) {
      const double g = c.background.At(u(81));
      YAML::Node m = o["material"];
      m["albedo"] = Seq({g, g * (0.97 + 0.05 * u(82)), g * (0.92 + 0.08 * u(83))});
      m["albedo_dark"] = Seq({0.6 * g, 0.6 * g, 0.6 * g});
    } else if (name == "drill") {
      if (u(50) >= c.drill_probability) continue;
      o.remove("motion");
      o["pose"]["translation_mm"] =
          Seq({c.drill_x_mm.At(u(51)), c.drill_y_mm.At(u(52)), 0.0});  // z: below, from the skull
    }
    kept.push_back(o);
  }
  if (!has_skull)
    throw InputError(c.base_scene.string() + ": needs an object named 'skull' (the specimen)");
  PlaceField(c, u, skull_z, kept);
  doc["objects"] = kept;
  YAML::Emitter out;
  out.SetDoublePrecision(17);
  out << doc;
  s.scene_yaml = out.c_str();
  return s;
}

}  // namespace twin::sim
