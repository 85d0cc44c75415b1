#include "validation/score/score.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "sim/camera.hpp"
#include "sim/frame_io.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

cv::Mat ReadAs(const fs::path& f, int type, const char* what) {
  const cv::Mat m = io::ReadImage(f);
  if (m.type() != type) {
    throw InputError(
        fmt::format("{}: not a {} image (OpenCV type {})", f.string(), what, m.type()));
  }
  return m;
}

void SameSize(const cv::Mat& estimate, const cv::Mat& truth, const std::string& frame) {
  if (estimate.size() != truth.size()) {
    throw InputError(fmt::format("the estimate is {}x{} but the frame {} is {}x{}", estimate.cols,
                                 estimate.rows, frame, truth.cols, truth.rows));
  }
}

// cam_left_from_<object> entries of poses.json. An object that is not rigid (none the scenes
// make) is an error only when it is asked for.
void ReadPoses(const nlohmann::json& poses, FrameTruth* t) {
  const std::string prefix = "cam_left_from_";
  for (auto it = poses.begin(); it != poses.end(); ++it) {
    if (it.key().rfind(prefix, 0) != 0) continue;
    try {
      t->cam_left_from[it.key().substr(prefix.size())] = RigidFromJson(it.value());
    } catch (const std::exception& e) {
      t->unusable_poses[it.key().substr(prefix.size())] = e.what();
    }
  }
}

}  // namespace

FrameTruth FrameTruth::Load(const fs::path& dir) {
  if (!fs::is_directory(dir))
    throw InputError(fmt::format("frame folder '{}' does not exist", dir.string()));
  FrameTruth t;
  t.source = dir.string();
  t.disparity_left = ReadAs(dir / "disparity_left.tiff", CV_32F, "float32");
  t.depth_left = ReadAs(dir / "depth_left.tiff", CV_32F, "float32");
  t.labels_left = ReadAs(dir / "labels_left.png", CV_8U, "8-bit one-channel");
  if (t.depth_left.size() != t.disparity_left.size() ||
      t.labels_left.size() != t.disparity_left.size())
    throw InputError(fmt::format("{}: the ground-truth images differ in size", dir.string()));
  t.cameras =
      RigCameras::FromJson(io::ReadJson(dir / "cameras.json"), (dir / "cameras.json").string());
  if (t.cameras.left.width_px != t.depth_left.cols || t.cameras.left.height_px != t.depth_left.rows)
    throw InputError(fmt::format("{}: cameras.json is for {}x{} images, the frame's are {}x{}",
                                 dir.string(), t.cameras.left.width_px, t.cameras.left.height_px,
                                 t.depth_left.cols, t.depth_left.rows));
  const nlohmann::json poses = io::ReadJson(dir / "poses.json");
  if (!poses.is_object())
    throw InputError(fmt::format("{}: not an object of poses", (dir / "poses.json").string()));
  ReadPoses(poses, &t);
  return t;
}

FrameTruth FrameTruth::Of(const sim::Scene& scene, const sim::StereoRig& rig,
                          const sim::Frame& frame) {
  FrameTruth t;
  t.source = "the rendered frame";
  // Copies: a renderer may reuse the frame's buffers for the next one.
  t.disparity_left = frame.disparity_left.clone();
  t.depth_left = frame.left().depth_mm.clone();
  t.labels_left = frame.left().labels.clone();
  t.cameras = RigCameras::Of(rig);
  ReadPoses(sim::PosesJson(scene, frame), &t);
  return t;
}

const Eigen::Isometry3d& FrameTruth::CamLeftFrom(const std::string& object) const {
  const auto bad = unusable_poses.find(object);
  if (bad != unusable_poses.end())
    throw InputError(fmt::format("{}: poses.json's 'cam_left_from_{}' is malformed ({})", source,
                                 object, bad->second));
  const auto it = cam_left_from.find(object);
  if (it == cam_left_from.end())
    throw InputError(fmt::format("{}: no object '{}' in poses.json", source, object));
  return it->second;
}

ErrorStats Statistics(std::vector<double> errors, size_t truth, bool remove_median,
                      const std::vector<double>& bad_thresholds) {
  ErrorStats s;
  s.truth = truth;
  s.estimated = errors.size();
  s.valid_fraction = truth ? static_cast<double>(s.estimated) / truth : 0;
  s.offset = remove_median ? report::Percentile(errors, 0.5) : 0;
  std::vector<double> abs_err;
  abs_err.reserve(errors.size());
  double sum2 = 0, sum = 0;
  for (double d : errors) {
    sum2 += (d - s.offset) * (d - s.offset);
    sum += d - s.offset;
    abs_err.push_back(std::abs(d - s.offset));
  }
  const auto n = static_cast<double>(errors.size());
  s.rmse = errors.empty() ? kNan : std::sqrt(sum2 / n);
  s.mean = errors.empty() ? kNan : sum / n;
  s.median_abs = report::Percentile(abs_err, 0.5);
  s.p95_abs = report::Percentile(abs_err, 0.95);
  for (double th : bad_thresholds) {
    const auto over = static_cast<double>(
        std::count_if(abs_err.begin(), abs_err.end(), [th](double e) { return e > th; }));
    s.bad.push_back({th, truth ? (over + static_cast<double>(truth - s.estimated)) / truth : kNan,
                     errors.empty() ? kNan : over / n});
  }
  return s;
}

nlohmann::json ToJson(const ErrorStats& s) {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  nlohmann::json j = {{"truth", s.truth},
                      {"estimated", s.estimated},
                      {"valid_fraction", s.valid_fraction},
                      {"offset", s.offset},
                      {"rmse", num(s.rmse)},
                      {"mean", num(s.mean)},
                      {"median_abs", num(s.median_abs)},
                      {"p95_abs", num(s.p95_abs)}};
  for (const BadFraction& b : s.bad) {
    std::string k = fmt::format("bad_{}", b.threshold);  // bad_0_5: dots would split a metric path
    std::replace(k.begin(), k.end(), '.', '_');
    j[k] = {{"of_all", num(b.of_all)}, {"of_valid", num(b.of_valid)}};
  }
  return j;
}

ErrorStats ScoreDisparity(const FrameTruth& t, const cv::Mat& estimate, DisparitySign sign) {
  SameSize(estimate, t.disparity_left, t.source);
  if (estimate.type() != CV_32F) throw InputError("a disparity estimate must be float (CV_32F)");
  const double s = sign == DisparitySign::kLeftMinusRight ? 1 : -1;
  std::vector<double> err;
  size_t truth = 0;
  for (int y = 0; y < estimate.rows; ++y) {
    for (int x = 0; x < estimate.cols; ++x) {
      const float g = t.disparity_left.at<float>(y, x), e = estimate.at<float>(y, x);
      if (!std::isfinite(g)) continue;
      ++truth;
      if (std::isfinite(e)) err.push_back(s * e - g);
    }
  }
  return Statistics(std::move(err), truth, false, {0.5, 1, 2});
}

DepthFrame ParseDepthFrame(const std::string& name) {
  if (name == "cam_left") return DepthFrame::kCamLeft;
  if (name == "lm") return DepthFrame::kLm;
  throw InputError(fmt::format("unknown depth frame '{}' (cam_left, lm)", name));
}

ErrorStats ScoreDepthMap(const FrameTruth& t, const cv::Mat& estimate, DepthFrame frame,
                         bool remove_offset, cv::Mat* error_map) {
  SameSize(estimate, t.depth_left, t.source);
  if (estimate.type() != CV_32F) throw InputError("a depth estimate must be float (CV_32F)");
  // The truth in the estimate's frame: z in cam_left, or rig z - d_c (lm).
  cv::Mat truth;
  if (frame == DepthFrame::kLm) {
    truth = RigDepthOfLeftPixels(t.cameras, t.depth_left) - t.cameras.convergence_distance_mm;
  } else {
    t.depth_left.convertTo(truth, CV_64F);
  }
  std::vector<double> err;
  size_t n = 0;
  for (int y = 0; y < estimate.rows; ++y) {
    for (int x = 0; x < estimate.cols; ++x) {
      // Truth: both cameras see the point and its depth is known in the estimate's frame.
      if (!std::isfinite(t.disparity_left.at<float>(y, x)) ||
          !std::isfinite(truth.at<double>(y, x)))
        continue;
      ++n;
      const float z = estimate.at<float>(y, x);
      if (std::isfinite(z)) err.push_back(z - truth.at<double>(y, x));
    }
  }
  ErrorStats s = Statistics(err, n, remove_offset, {0.05, 0.1, 0.2});
  if (error_map != nullptr) {
    *error_map = cv::Mat(estimate.size(), CV_32F, cv::Scalar(kNan));
    for (int y = 0; y < estimate.rows; ++y) {
      for (int x = 0; x < estimate.cols; ++x) {
        const float z = estimate.at<float>(y, x);
        if (std::isfinite(z) && std::isfinite(t.disparity_left.at<float>(y, x)) &&
            std::isfinite(truth.at<double>(y, x)))
          error_map->at<float>(y, x) = static_cast<float>(z - truth.at<double>(y, x) - s.offset);
      }
    }
  }
  return s;
}

ErrorStats ScoreDepthCloud(const FrameTruth& t, const io::ColoredCloud& cloud, bool remove_offset) {
  if (cloud.points_mm.empty()) throw InputError("the cloud to score is empty");
  const cv::Mat& d = t.depth_left;
  size_t surface = 0;  // pixels both cameras see: what a complete cloud covers
  for (int y = 0; y < d.rows; ++y) {
    for (int x = 0; x < d.cols; ++x)
      surface +=
          std::isfinite(d.at<float>(y, x)) && std::isfinite(t.disparity_left.at<float>(y, x));
  }
  std::vector<double> err;
  cv::Mat hit(d.size(), CV_8U, cv::Scalar(0));
  for (const Eigen::Vector3f& pf : cloud.points_mm) {
    const Eigen::Vector3d p = pf.cast<double>();
    Eigen::Vector2d px;
    if (!p.allFinite() || !sim::ProjectToPixel(t.cameras.left, p, &px)) continue;
    if (!(px.x() >= 0 && px.y() >= 0 && px.x() < d.cols - 1 && px.y() < d.rows - 1)) continue;
    const int x0 = static_cast<int>(std::floor(px.x())), y0 = static_cast<int>(std::floor(px.y()));
    // Bilinear over the four pixel centres around the projection, all on surface both see.
    const double fx = px.x() - x0, fy = px.y() - y0;
    double z = 0;
    bool ok = true;
    for (int k = 0; k < 4 && ok; ++k) {
      const int dx = k & 1, dy = k >> 1;
      const float zk = d.at<float>(y0 + dy, x0 + dx);
      ok = std::isfinite(zk) && std::isfinite(t.disparity_left.at<float>(y0 + dy, x0 + dx));
      z += (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy) * zk;
    }
    if (!ok) continue;
    err.push_back(p.z() - z);
    hit.at<uint8_t>(static_cast<int>(std::lround(px.y())), static_cast<int>(std::lround(px.x()))) =
        1;
  }
  const size_t given = cloud.points_mm.size();
  ErrorStats s = Statistics(std::move(err), given, remove_offset, {0.05, 0.1, 0.2});
  // For a cloud: truth = the points given, estimated = those on the seen surface; the valid
  // fraction is the coverage of that surface (a one-point cloud scores its point, not 100 %).
  s.valid_fraction = surface ? static_cast<double>(cv::countNonZero(hit)) / surface : 0;
  return s;
}

pipeline::SegmentationScores ScoreSegmentation(const FrameTruth& t, const cv::Mat& labels) {
  SameSize(labels, t.labels_left, t.source);
  if (labels.type() != CV_8U)
    throw InputError("a label estimate must be an 8-bit one-channel image of class ids");
  pipeline::SegmentationScores s(static_cast<int>(io::LabelTable().size()));
  s.Add(t.labels_left, labels);
  return s;
}

nlohmann::json ToJson(const pipeline::SegmentationScores& s) {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  nlohmann::json iou;
  for (int c = 0; c < s.classes; ++c) {
    const std::string name = c < static_cast<int>(io::LabelTable().size())
                                 ? io::LabelTable()[c].name
                                 : fmt::format("class_{}", c);
    iou[name] = num(s.Iou(c));
  }
  return {{"miou", num(s.MeanIou())}, {"iou", iou}};
}

PoseScore ScorePose(const Eigen::Isometry3d& est, const PoseTruth& t, const ModelPoints& model) {
  PoseScore s;
  const geom::PoseError e = geom::PoseErrorOf(est, t.frame_from_model);
  s.e_t_mm = e.t_mm;
  s.e_r_deg = e.r_deg;
  // The bregma error along the skull's axes (x right, y rostral, z dorsal).
  s.bregma_d_mm =
      t.frame_from_model.linear().transpose() * (est * Eigen::Vector3d::Zero() - t.bregma);
  s.bregma_mm = s.bregma_d_mm.norm();
  const Eigen::AngleAxisd aa(t.frame_from_model.linear().transpose() * est.linear());
  s.r_axes_deg = aa.axis() * aa.angle() * 180.0 / std::numbers::pi;
  s.lambda_mm = (est * model.lambda - t.lambda).norm();
  if (model.rim.size() != t.rim.size())
    throw std::logic_error("ScorePose: the model's and the truth's rims differ in size");
  for (size_t i = 0; i < t.rim.size(); ++i)
    s.rim_mm += (est * model.rim[i] - t.rim[i]).norm() / t.rim.size();
  return s;
}

PoseTruth CamLeftTruth(const Eigen::Isometry3d& cam_left_from_skull, const Eigen::Vector3d& lambda,
                       const std::vector<Eigen::Vector3d>& rim) {
  PoseTruth t;
  t.frame_from_model = cam_left_from_skull;
  t.bregma = cam_left_from_skull * Eigen::Vector3d::Zero();
  t.lambda = cam_left_from_skull * lambda;
  for (const Eigen::Vector3d& p : rim) t.rim.push_back(cam_left_from_skull * p);
  return t;
}

PoseTruth LmTruth(const LmMapper& map, const Eigen::Isometry3d& lm_from_skull,
                  const Eigen::Isometry3d& cam_left_from_skull, const Eigen::Vector3d& lambda,
                  const std::vector<Eigen::Vector3d>& rim) {
  auto mapped = [&](const Eigen::Vector3d& p_in_skull) {
    Eigen::Vector3d q;
    if (!map.Map(cam_left_from_skull * p_in_skull, &q)) q = Eigen::Vector3d::Constant(kNan);
    return q;
  };
  PoseTruth t;
  t.frame_from_model = lm_from_skull;
  t.bregma = mapped(Eigen::Vector3d::Zero());
  t.lambda = mapped(lambda);
  for (const Eigen::Vector3d& p : rim) t.rim.push_back(mapped(p));
  return t;
}

std::map<int, std::optional<Eigen::Isometry3d>> ReadPoseEstimates(const fs::path& f) {
  std::map<int, std::optional<Eigen::Isometry3d>> out;
  const std::string name = f.string();
  auto add = [&](int frame, std::optional<Eigen::Isometry3d> pose) {
    if (frame < 0) throw InputError(fmt::format("{}: frame {} is negative", name, frame));
    if (out.count(frame)) throw InputError(fmt::format("{}: frame {} is given twice", name, frame));
    out[frame] = pose;
  };
  if (f.extension() == ".csv") {
    std::istringstream in(io::ReadFile(f));
    std::string line;
    int line_no = 0;
    while (std::getline(in, line)) {
      ++line_no;
      if (!line.empty() && line.back() == '\r') line.pop_back();
      if (line.empty() || line[0] == '#' || line.rfind("frame", 0) == 0) continue;
      std::vector<std::string> cells;
      std::stringstream ls(line);
      for (std::string c; std::getline(ls, c, ',');) cells.push_back(c);
      if (!line.empty() && line.back() == ',') cells.emplace_back();
      try {
        size_t used = 0;
        const int frame = std::stoi(cells.at(0), &used);
        if (used != cells[0].size()) throw std::invalid_argument("frame is not an integer");
        const bool failed = std::all_of(cells.begin() + 1, cells.end(),
                                        [](const std::string& c) { return c.empty(); });
        if (failed) {
          add(frame, std::nullopt);
          continue;
        }
        if (cells.size() != 17) throw std::invalid_argument("not frame + 16 numbers");
        nlohmann::json rows = nlohmann::json::array();
        for (int r = 0; r < 4; ++r) {
          nlohmann::json row = nlohmann::json::array();
          for (int c = 0; c < 4; ++c) {
            const std::string& cell = cells[1 + 4 * r + c];
            const double v = std::stod(cell, &used);
            if (used != cell.size()) throw std::invalid_argument("'" + cell + "' is not a number");
            row.push_back(v);
          }
          rows.push_back(row);
        }
        add(frame, RigidFromJson(rows));
      } catch (const InputError&) {
        throw;
      } catch (const std::exception& e) {
        throw InputError(fmt::format("{}: line {}: {}", name, line_no, e.what()));
      }
    }
  } else {
    const nlohmann::json j = io::ReadJson(f);
    const nlohmann::json& list = j.is_object() && j.contains("poses") ? j.at("poses") : j;
    if (!list.is_array())
      throw InputError(fmt::format("{}: expected {{\"poses\": [...]}} or an array", name));
    for (size_t i = 0; i < list.size(); ++i) {
      const nlohmann::json& e = list[i];
      try {
        const int frame = e.at("frame").get<int>();
        const bool failed = (e.contains("success") && !e.at("success").get<bool>()) ||
                            !e.contains("target_from_source") ||
                            e.at("target_from_source").is_null();
        add(frame, failed
                       ? std::nullopt
                       : std::optional<Eigen::Isometry3d>(RigidFromJson(e["target_from_source"])));
      } catch (const InputError&) {
        throw;
      } catch (const std::exception& ex) {
        throw InputError(fmt::format("{}: poses[{}]: {}", name, i, ex.what()));
      }
    }
  }
  if (out.empty()) throw InputError(fmt::format("{}: no pose estimates", name));
  return out;
}

void WritePoseEstimates(const fs::path& f,
                        const std::map<int, std::optional<Eigen::Isometry3d>>& poses,
                        const std::string& frame_name) {
  nlohmann::json list = nlohmann::json::array();
  for (const auto& [frame, pose] : poses) {
    list.push_back(
        {{"frame", frame},
         {"target_from_source", pose ? geom::MatrixJson(*pose) : nlohmann::json(nullptr)}});
  }
  io::WriteJsonAtomic(
      f, {{"frame", frame_name + "_from_model, mm; null: the frame failed"}, {"poses", list}});
}

namespace {

// The .npy format (NumPy's own, version 1-3): magic, header length, a Python dict literal header,
// then the raw array. Only what a disparity or depth map needs.
cv::Mat ReadNpy(const fs::path& f) {
  const std::string bytes = io::ReadFile(f);
  const std::string name = f.string();
  if (bytes.size() < 10 || bytes.compare(0, 6, "\x93NUMPY") != 0)
    throw InputError(fmt::format("{}: not a .npy file", name));
  const auto major = static_cast<unsigned char>(bytes[6]);
  size_t header_len = 0, start = 0;
  if (major == 1) {
    header_len = static_cast<unsigned char>(bytes[8]) | (static_cast<unsigned char>(bytes[9]) << 8);
    start = 10;
  } else if (major == 2 || major == 3) {
    if (bytes.size() < 12) throw InputError(fmt::format("{}: truncated .npy header", name));
    for (int i = 3; i >= 0; --i)
      header_len = (header_len << 8) | static_cast<unsigned char>(bytes[8 + i]);
    start = 12;
  } else {
    throw InputError(fmt::format("{}: .npy version {} is not supported", name, major));
  }
  if (start + header_len > bytes.size())
    throw InputError(fmt::format("{}: truncated .npy header", name));
  const std::string h = bytes.substr(start, header_len);
  auto value_of = [&](const std::string& key) {
    const size_t k = h.find("'" + key + "'");
    if (k == std::string::npos)
      throw InputError(fmt::format("{}: .npy header has no {}", name, key));
    size_t v = h.find(':', k);
    if (v == std::string::npos) throw InputError(fmt::format("{}: bad .npy header", name));
    ++v;
    while (v < h.size() && h[v] == ' ') ++v;
    return h.substr(v);
  };
  const std::string descr = value_of("descr");
  const std::string fortran = value_of("fortran_order");
  const std::string shape = value_of("shape");
  if (fortran.rfind("False", 0) != 0)
    throw InputError(fmt::format("{}: Fortran-ordered .npy is not supported (save C order)", name));
  int type = -1;
  size_t elem = 0;
  if (descr.rfind("'<f4'", 0) == 0) type = CV_32F, elem = 4;
  if (descr.rfind("'<f8'", 0) == 0) type = CV_64F, elem = 8;
  if (descr.rfind("'<u2'", 0) == 0) type = CV_16U, elem = 2;
  if (descr.rfind("'<i2'", 0) == 0) type = CV_16S, elem = 2;
  if (type < 0)
    throw InputError(fmt::format("{}: .npy dtype {} is not supported (<f4, <f8, <u2, <i2)", name,
                                 descr.substr(0, descr.find(','))));
  // "(rows, cols)" and nothing else; each dimension below 2^20 (a frame, not a volume).
  long long rows = 0, cols = 0;
  int used = 0;
  const std::string dims = shape.substr(0, shape.find(')') + 1);
  if (std::sscanf(dims.c_str(), "(%7lld, %7lld)%n", &rows, &cols, &used) != 2 ||
      used != static_cast<int>(dims.size()) || rows <= 0 || cols <= 0 || rows >= (1 << 20) ||
      cols >= (1 << 20))
    throw InputError(fmt::format("{}: .npy shape {} is not a 2-D image", name, dims));
  const size_t data = start + header_len,
               need = static_cast<size_t>(rows) * static_cast<size_t>(cols) * elem;
  if (bytes.size() - data != need)
    throw InputError(fmt::format("{}: .npy holds {} data bytes, its shape needs {}", name,
                                 bytes.size() - data, need));
  cv::Mat m(static_cast<int>(rows), static_cast<int>(cols), type);
  std::memcpy(m.data, bytes.data() + data, need);
  return m;
}

}  // namespace

cv::Mat ReadFloatEstimate(const fs::path& f, double png_scale) {
  cv::Mat m;
  if (f.extension() == ".npy") {
    m = ReadNpy(f);
  } else {
    m = io::ReadImage(f);
  }
  if (m.channels() != 1)
    throw InputError(fmt::format("{}: {} channels; an estimate has one", f.string(), m.channels()));
  cv::Mat out;
  if (m.depth() == CV_16U || m.depth() == CV_16S || m.depth() == CV_8U) {
    if (!(png_scale > 0))
      throw InputError(
          fmt::format("{}: an integer image needs --scale (value = pixel / scale)", f.string()));
    m.convertTo(out, CV_32F, 1.0 / png_scale);
    // Unsigned images mark "no estimate" with 0 (KITTI); a signed one can hold a real 0.
    if (m.depth() != CV_16S) out.setTo(std::numeric_limits<float>::quiet_NaN(), m == 0);
  } else if (m.depth() == CV_32F || m.depth() == CV_64F) {
    m.convertTo(out, CV_32F);
  } else {
    throw InputError(fmt::format("{}: pixel type {} is not an estimate", f.string(), m.depth()));
  }
  return out;
}

}  // namespace twin::validation
