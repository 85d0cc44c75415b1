#include "validation/experiments/field_colour.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "validation/report/csv.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
namespace {

constexpr int kMinRegionPixels = 20;

std::vector<std::string> SplitCsvLine(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream ss(line);
  std::string cell;
  while (std::getline(ss, cell, ',')) {
    while (!cell.empty() && (cell.back() == '\r' || cell.back() == ' ')) cell.pop_back();
    out.push_back(cell);
  }
  return out;
}

double ParseNumber(const std::string& s, const std::string& where) {
  size_t used = 0;
  double v = 0;
  try {
    v = std::stod(s, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != s.size() || s.empty() || !std::isfinite(v))
    throw InputError(fmt::format("{}: '{}' is not a number", where, s));
  return v;
}

// Skull-axis coordinates (mm) of pixel (x, y): s along lambda->bregma from bregma, t across.
struct Axis {
  Eigen::Vector2d origin, u, v;
  double mm_per_px = 0, length_mm = 0;
  explicit Axis(const LandmarkedImage& im) {
    origin = im.bregma_px;
    const Eigen::Vector2d d = im.bregma_px - im.lambda_px;
    u = d.normalized();
    v = Eigen::Vector2d(-u.y(), u.x());
    mm_per_px = im.pixel_um / 1000;
    length_mm = d.norm() * mm_per_px;
  }
  Eigen::Vector2d At(double x, double y) const {
    const Eigen::Vector2d p = Eigen::Vector2d(x, y) - origin;
    return {p.dot(u) * mm_per_px, p.dot(v) * mm_per_px};
  }
};

LabStats Stats(const cv::Mat& lab, const cv::Mat& mask) {
  LabStats s;
  s.pixels = cv::countNonZero(mask);
  if (s.pixels == 0) return s;
  cv::Scalar mean, sd;
  cv::meanStdDev(lab, mean, sd, mask);
  s.mean = {mean[0], mean[1], mean[2]};
  s.stddev = {sd[0], sd[1], sd[2]};
  return s;
}

cv::Mat ToLab(const cv::Mat& bgr8) {
  cv::Mat f, lab;
  bgr8.convertTo(f, CV_32FC3, 1.0 / 255);
  cv::cvtColor(f, lab, cv::COLOR_BGR2Lab);
  return lab;
}

nlohmann::json StatsJson(const LabStats& s) {
  return {{"pixels", s.pixels},   {"L", s.mean.x()},      {"a", s.mean.y()},     {"b", s.mean.z()},
          {"sd_L", s.stddev.x()}, {"sd_a", s.stddev.y()}, {"sd_b", s.stddev.z()}};
}

}  // namespace

namespace {

// The rows of a CSV table that must have `columns` (among others), each cell by its column's
// name, with "file:line" for messages; blank lines are skipped.
struct CsvRow {
  std::string where;
  std::map<std::string, std::string> cell;
};
std::vector<CsvRow> ReadCsvTable(const fs::path& csv, const std::vector<std::string>& columns) {
  std::stringstream in(io::ReadFile(csv));
  std::string line;
  if (!std::getline(in, line)) throw InputError(fmt::format("{}: empty table", csv.string()));
  const std::vector<std::string> header = SplitCsvLine(line);
  std::string wanted;
  for (const std::string& c : columns) wanted += (wanted.empty() ? "" : ",") + c;
  for (const std::string& c : columns) {
    if (std::find(header.begin(), header.end(), c) == header.end())
      throw InputError(fmt::format("{}: no column '{}' (needs {})", csv.string(), c, wanted));
  }
  std::vector<CsvRow> rows;
  for (int n = 2; std::getline(in, line); ++n) {
    if (line.find_first_not_of(" \r") == std::string::npos) continue;
    const std::vector<std::string> cells = SplitCsvLine(line);
    CsvRow row{fmt::format("{}:{}", csv.string(), n), {}};
    if (cells.size() < header.size())
      throw InputError(
          fmt::format("{}: {} cells, the header has {}", row.where, cells.size(), header.size()));
    for (size_t i = 0; i < header.size(); ++i) row.cell[header[i]] = cells[i];
    rows.push_back(std::move(row));
  }
  return rows;
}

}  // namespace

std::vector<LandmarkedImage> ReadLandmarkTruth(const fs::path& csv) {
  std::vector<LandmarkedImage> out;
  for (CsvRow& row :
       ReadCsvTable(csv, {"image", "bregma_x", "bregma_y", "lambda_x", "lambda_y", "pixel_um"})) {
    const std::string& where = row.where;
    auto number = [&](const char* c) { return ParseNumber(row.cell[c], where); };
    LandmarkedImage im;
    im.name = row.cell["image"];
    im.image = csv.parent_path() / im.name;
    if (!io::IsFile(im.image))
      throw InputError(fmt::format("{}: image '{}' does not exist", where, im.image.string()));
    im.bregma_px = {number("bregma_x"), number("bregma_y")};
    im.lambda_px = {number("lambda_x"), number("lambda_y")};
    im.pixel_um = number("pixel_um");
    if (!(im.pixel_um > 0)) throw InputError(fmt::format("{}: pixel_um must be > 0", where));
    if ((im.bregma_px - im.lambda_px).norm() < 2)
      throw InputError(fmt::format("{}: bregma and lambda are the same point", where));
    out.push_back(std::move(im));
  }
  if (out.empty()) throw InputError(fmt::format("{}: no images listed", csv.string()));
  return out;
}

void ReadFurPoints(const fs::path& csv, std::vector<LandmarkedImage>* images) {
  for (CsvRow& row : ReadCsvTable(csv, {"image", "fur_x", "fur_y"})) {
    const std::string& name = row.cell["image"];
    auto it = std::find_if(images->begin(), images->end(),
                           [&](const LandmarkedImage& im) { return im.name == name; });
    if (it == images->end())
      throw InputError(fmt::format("{}: '{}' is not in the truth table", row.where, name));
    it->fur_px = {ParseNumber(row.cell["fur_x"], row.where),
                  ParseNumber(row.cell["fur_y"], row.where)};
  }
}

std::vector<LandmarkedImage> ReadDatasetLandmarks(const fs::path& dir, const std::string& split,
                                                  int limit) {
  const fs::path meta = dir / "meta";
  if (!fs::is_directory(meta))
    throw InputError(
        fmt::format("{}: no meta/ (a folder written by `mscs-twin dataset`?)", dir.string()));
  std::vector<fs::path> files;
  for (const fs::directory_entry& e : fs::directory_iterator(meta)) {
    if (e.path().extension() == ".json" && e.path().filename().string()[0] != '.')
      files.push_back(e.path());
  }
  std::sort(files.begin(), files.end());
  std::vector<LandmarkedImage> out;
  for (const fs::path& f : files) {
    if (limit >= 0 && static_cast<int>(out.size()) >= limit) break;
    const nlohmann::json j = io::ReadJson(f);
    if (j.value("split", "") != split) continue;
    for (const nlohmann::json& v : j.at("views")) {
      if (limit >= 0 && static_cast<int>(out.size()) >= limit) break;
      if (!v.contains("bregma_px") || !v.contains("lambda_px") || !v.contains("pixel_um"))
        throw InputError(fmt::format(
            "{}: no bregma_px, lambda_px or pixel_um (made before the dataset wrote them?)",
            f.string()));
      LandmarkedImage im;
      im.name = v.at("image").get<std::string>();
      im.image = dir / ("images_prepped_" + split) / im.name;
      im.bregma_px = {v["bregma_px"][0].get<double>(), v["bregma_px"][1].get<double>()};
      im.lambda_px = {v["lambda_px"][0].get<double>(), v["lambda_px"][1].get<double>()};
      im.pixel_um = v["pixel_um"].get<double>();
      im.visible = v.value("bregma_visible", false) && v.value("lambda_visible", false);
      im.labels = dir / ("annotations_prepped_" + split) / v.at("annotation").get<std::string>();
      if (v.contains("fur_px") && v["fur_px"].is_array())
        im.fur_px = {v["fur_px"][0].get<double>(), v["fur_px"][1].get<double>()};
      out.push_back(std::move(im));
    }
  }
  if (out.empty())
    throw InputError(fmt::format("{}: no samples in the {} split", dir.string(), split));
  return out;
}

FieldRegions MeasureRegions(const cv::Mat& lab, const LandmarkedImage& im) {
  const Axis axis(im);
  const double len = axis.length_mm;
  FieldRegions r;
  r.bone = cv::Mat::zeros(lab.size(), CV_8U);
  r.suture = cv::Mat::zeros(lab.size(), CV_8U);
  r.fur = cv::Mat::zeros(lab.size(), CV_8U);
  // The darkest pixel of the midline band in each 1-pixel step of s.
  std::map<long, std::pair<float, cv::Point>> darkest;
  const bool has_fur = im.fur_px.allFinite();
  const Eigen::Vector2d fur = has_fur ? axis.At(im.fur_px.x(), im.fur_px.y()) : Eigen::Vector2d();
  for (int y = 0; y < lab.rows; ++y) {
    const cv::Vec3f* row = lab.ptr<cv::Vec3f>(y);
    for (int x = 0; x < lab.cols; ++x) {
      const Eigen::Vector2d st = axis.At(x, y);
      const double s = st.x(), t = std::abs(st.y());
      const bool between = s >= -0.85 * len && s <= -0.15 * len;
      if (between && t >= 0.5 && t <= 2.0) r.bone.at<uint8_t>(y, x) = 255;
      if (between && t <= 0.25) {
        const long step = std::lround(s / axis.mm_per_px);
        auto it = darkest.find(step);
        if (it == darkest.end() || row[x][0] < it->second.first)
          darkest[step] = {row[x][0], cv::Point(x, y)};
      }
      if (has_fur && (st - fur).cwiseAbs().maxCoeff() <= 1.0) r.fur.at<uint8_t>(y, x) = 255;
    }
  }
  for (const auto& [step, v] : darkest) r.suture.at<uint8_t>(v.second) = 255;
  return r;
}

void ColourOptions::Check() const {
  if (truth.empty() == data_dir.empty())
    throw InputError("experiment colour: give one of --truth (photographs) and --data (a dataset)");
  if (split != "train" && split != "test")
    throw InputError(fmt::format("--split must be train or test, got '{}'", split));
  if (limit < -1 || limit == 0) throw InputError("--limit must be >= 1");
  if (!fur_points.empty() && truth.empty())
    throw InputError("--fur-points goes with --truth (a dataset's meta has its own)");
  if (!reference.empty() && !io::IsFile(reference))
    throw InputError(fmt::format("--reference '{}' does not exist", reference.string()));
}

ColourResult RunColourExperiment(const ColourOptions& o, const Log& log) {
  o.Check();
  std::vector<LandmarkedImage> images = o.truth.empty()
                                            ? ReadDatasetLandmarks(o.data_dir, o.split, o.limit)
                                            : ReadLandmarkTruth(o.truth);
  if (o.limit >= 0 && static_cast<int>(images.size()) > o.limit) images.resize(o.limit);
  if (!o.fur_points.empty()) ReadFurPoints(o.fur_points, &images);
  // The reference is read before any work: a wrong file costs nothing.
  struct Reference {
    Eigen::Vector3d mean;
    int images = 0;
  };
  std::array<Reference, 3> reference;
  double reference_spread_a = 0;
  if (!o.reference.empty()) {
    const nlohmann::json ref = io::ReadJson(o.reference);
    try {
      for (int k = 0; k < 3; ++k) {
        const nlohmann::json& q = ref.at("colour").at(kFieldRegionNames[k]);
        reference[k].mean = {q.at("L").get<double>(), q.at("a").get<double>(),
                             q.at("b").get<double>()};
        reference[k].images = q.at("images").get<int>();
        if (k == 0) reference_spread_a = q.at("spread_a").get<double>();
      }
    } catch (const nlohmann::json::exception& e) {
      throw InputError(fmt::format("--reference '{}' is not an `experiment colour` result: {}",
                                   o.reference.string(), e.what()));
    }
  }
  io::CreateOutputFolder(o.out_dir / "regions");
  ColourResult r;
  r.source = o.truth.empty() ? o.data_dir.string() : o.truth.string();
  std::vector<std::vector<std::string>> rows;
  for (const LandmarkedImage& im : images) {
    const cv::Mat bgr = io::ReadImage(im.image, 1 /*IMREAD_COLOR*/);
    const cv::Mat lab = ToLab(bgr);
    const FieldRegions reg = MeasureRegions(lab, im);
    const cv::Mat* masks[3] = {&reg.bone, &reg.suture, &reg.fur};
    std::array<LabStats, 3> st;
    std::vector<std::string> row = {im.name};
    for (int k = 0; k < 3; ++k) {
      st[k] = Stats(lab, *masks[k]);
      row.push_back(std::to_string(st[k].pixels));
      for (int c = 0; c < 3; ++c) row.push_back(fmt::format("{:.2f}", st[k].mean[c]));
      row.push_back(fmt::format("{:.2f}", st[k].stddev.y()));
    }
    rows.push_back(row);
    r.images.push_back(im.name);
    r.per_image.push_back(st);
    // An overlay of the regions, to check where they fell: bone green, suture blue, fur yellow.
    cv::Mat overlay = bgr.clone();
    const cv::Scalar colours[3] = {{0, 255, 0}, {255, 64, 0}, {0, 255, 255}};
    for (int k = 0; k < 3; ++k) {
      cv::Mat tint(bgr.size(), CV_8UC3, colours[k]);
      cv::Mat blended;
      cv::addWeighted(bgr, 0.5, tint, 0.5, 0, blended);
      blended.copyTo(overlay, *masks[k]);
    }
    cv::circle(overlay, cv::Point2d(im.bregma_px.x(), im.bregma_px.y()), 4, {255, 0, 255}, -1);
    cv::circle(overlay, cv::Point2d(im.lambda_px.x(), im.lambda_px.y()), 4, {255, 255, 0}, -1);
    io::WritePng(o.out_dir / "regions" / (fs::path(im.name).stem().string() + ".png"), overlay);
  }
  for (int k = 0; k < 3; ++k) {
    RegionSummary& s = r.summary[k];
    std::vector<const LabStats*> used;
    for (const auto& st : r.per_image) {
      if (st[k].pixels >= kMinRegionPixels) used.push_back(&st[k]);
    }
    s.images = static_cast<int>(used.size());
    if (used.empty()) continue;
    for (const LabStats* st : used) s.mean += st->mean / used.size();
    Eigen::Vector3d var = Eigen::Vector3d::Zero();
    for (const LabStats* st : used) {
      const Eigen::Vector3d d = st->mean - s.mean;
      var += (st->stddev.cwiseProduct(st->stddev) + d.cwiseProduct(d)) / used.size();
    }
    s.spread = var.cwiseSqrt();
  }
  if (!o.reference.empty()) {
    for (int k = 0; k < 3; ++k) {
      // A region without images has no colour to compare.
      r.delta_e[k] = r.summary[k].images > 0 && reference[k].images > 0
                         ? (r.summary[k].mean - reference[k].mean).norm()
                         : std::nan("");
    }
    r.bone_a_spread_ratio = r.summary[0].spread.y() / reference_spread_a;
    r.compared = true;
  }
  std::vector<std::string> header = {"image"};
  for (const char* name : kFieldRegionNames) {
    for (const char* f : {"pixels", "L", "a", "b", "sd_a"})
      header.push_back(fmt::format("{}_{}", name, f));
  }
  report::WriteCsv(o.out_dir / "colour.csv", header, rows);
  for (int k = 0; k < 3; ++k) {
    const RegionSummary& s = r.summary[k];
    log(fmt::format(
        "colour: {:6s} L* {:5.1f} a* {:5.1f} b* {:5.1f} (spread {:4.1f} {:4.1f} {:4.1f}) "
        "over {} images{}",
        kFieldRegionNames[k], s.mean.x(), s.mean.y(), s.mean.z(), s.spread.x(), s.spread.y(),
        s.spread.z(), s.images,
        !r.compared                   ? ""
        : std::isfinite(r.delta_e[k]) ? fmt::format(", ΔE {:.1f} to the reference", r.delta_e[k])
                                      : ", no ΔE (a side has no images)"));
  }
  if (r.compared)
    log(fmt::format("colour: bone a* spread {:.2f} x the reference's", r.bone_a_spread_ratio));
  return r;
}

nlohmann::json ToJson(const ColourResult& r) {
  nlohmann::json j;
  j["source"] = r.source;
  nlohmann::json colour;
  for (int k = 0; k < 3; ++k) {
    const RegionSummary& s = r.summary[k];
    nlohmann::json q = {{"images", s.images},       {"L", s.mean.x()},
                        {"a", s.mean.y()},          {"b", s.mean.z()},
                        {"spread_L", s.spread.x()}, {"spread_a", s.spread.y()},
                        {"spread_b", s.spread.z()}};
    if (r.compared)
      q["delta_e"] = std::isfinite(r.delta_e[k]) ? nlohmann::json(r.delta_e[k]) : nlohmann::json();
    colour[kFieldRegionNames[k]] = q;
  }
  if (r.compared) colour["bone"]["a_spread_ratio"] = r.bone_a_spread_ratio;
  j["colour"] = colour;
  nlohmann::json per = nlohmann::json::array();
  for (size_t i = 0; i < r.images.size(); ++i) {
    nlohmann::json e = {{"image", r.images[i]}};
    for (int k = 0; k < 3; ++k) e[kFieldRegionNames[k]] = StatsJson(r.per_image[i][k]);
    per.push_back(e);
  }
  j["images"] = per;
  return j;
}

}  // namespace twin::validation
