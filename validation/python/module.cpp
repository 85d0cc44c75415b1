// The bench from Python (package mscs_twin, module _core): scenes, frames as NumPy arrays.
// Frames and units as the C++ API (validation/api/bench.hpp, DESIGN.md): images are the rig's
// views, depth is z in each camera's frame (mm), disparity x_left - x_right (px) of the left
// view's pixels, poses are 4x4 cam_left_from_<object> (mm).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <Eigen/Dense>  // before OpenCV's Eigen header
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "nlohmann/json.hpp"
#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/landmarks/locate.hpp"
#include "pipeline/registration/register.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "sim/dataset.hpp"
#include "validation/api/bench.hpp"
#include "validation/assets.hpp"
#include "validation/cli/cli.hpp"
#include "validation/dataset/dataset_files.hpp"
#include "validation/ground_truth/ground_truth.hpp"
#include "validation/python/convert.hpp"
#include "validation/registration/register_files.hpp"
#include "validation/report/stats.hpp"
#include "validation/score/score.hpp"
#include "validation/score/score_files.hpp"
#include "validation/segmentation/segment_files.hpp"
#include "validation/stereo/stereo_files.hpp"

namespace py = pybind11;

namespace {

using twin::bench::Bench;
using twin::python::CloudFromPython;
using twin::python::CloudToPython;
using twin::python::Flags;
using twin::python::FloatImage;
using twin::python::Image8;
using twin::python::JsonToPython;
using twin::python::Labels8;
using twin::python::MatArray;
using twin::python::Matrix4;
using twin::python::Overrides;
using twin::python::Rgb;
using twin::python::Sgbm;
using twin::python::Transform;

py::dict Camera(const twin::sim::Intrinsics& in) {
  py::array_t<double> k({3, 3});
  auto r = k.mutable_unchecked<2>();
  const Eigen::Matrix3d km = in.K();
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r(i, j) = km(i, j);
  const auto d = in.distortion.ToOpenCv();
  py::dict c;
  c["K"] = k;
  c["dist"] = py::array_t<double>(5, d.data());
  c["size"] = py::make_tuple(in.width_px, in.height_px);
  return c;
}

// A rendered frame: the arrays own (share) the C++ buffers, so a Frame outlives its Bench.
struct PyFrame {
  int index = 0;
  py::array left, right, depth_left, depth_right, disparity, vparallax, normals, normals_right,
      labels_left, labels_right;
  py::dict cameras, poses;
  // What the scores compare with, made on first use (a render need not pay for it).
  std::shared_ptr<const Bench> bench;
  std::shared_ptr<const twin::sim::Frame> frame;
  mutable std::shared_ptr<const twin::validation::FrameTruth> truth;
  const twin::validation::FrameTruth& Truth() const {
    if (!truth) truth = std::make_shared<const twin::validation::FrameTruth>(bench->Truth(*frame));
    return *truth;
  }
};

PyFrame ToPython(const Bench& bench, twin::sim::Frame f) {
  PyFrame p;
  p.index = f.index;
  p.bench = std::make_shared<const Bench>(bench);
  // RGB for Python (the renderer keeps OpenCV's BGR): one conversion into the array's buffer.
  cv::Mat rgb[2];
  for (int s = 0; s < 2; ++s) cv::cvtColor(f.camera[s].rgb, rgb[s], cv::COLOR_BGR2RGB);
  p.left = MatArray<uint8_t>(rgb[0]);
  p.right = MatArray<uint8_t>(rgb[1]);
  p.depth_left = MatArray<float>(f.left().depth_mm);
  p.depth_right = MatArray<float>(f.right().depth_mm);
  p.disparity = MatArray<float>(f.disparity_left);
  p.vparallax = MatArray<float>(f.vparallax_left);
  p.normals = MatArray<float>(f.left().normals);
  p.normals_right = MatArray<float>(f.right().normals);
  p.labels_left = MatArray<uint8_t>(f.left().labels);
  p.labels_right = MatArray<uint8_t>(f.right().labels);
  const twin::sim::StereoRig& rig = bench.rig();
  p.cameras["left"] = Camera(rig.intrinsics(twin::sim::Side::kLeft));
  p.cameras["right"] = Camera(rig.intrinsics(twin::sim::Side::kRight));
  p.cameras["right_from_left"] = Matrix4(rig.right_from_left());
  const auto& objects = bench.scene().objects;
  for (size_t i = 0; i < objects.size() && i < f.cam_left_from_object.size(); ++i)
    p.poses[py::str(objects[i].name)] = Matrix4(f.cam_left_from_object[i]);
  p.frame = std::make_shared<const twin::sim::Frame>(std::move(f));
  return p;
}

// A registration's outcome; `json` is what `mscs-twin register` prints.
struct PyRegistration {
  bool success = false, ambiguous = false;
  std::string reason;
  py::array target_from_source;
  double fitness = 0, inlier_rmse_mm = 0;
  py::object json;
};

// A segmenter loaded once; calls are serialised (libtorch's module is not shared across calls).
struct PySegmenter {
  std::string path;
  std::shared_ptr<twin::pipeline::Segmenter> model;
  std::shared_ptr<std::mutex> mutex = std::make_shared<std::mutex>();
  cv::Mat Segment(const cv::Mat& bgr) const {
    std::lock_guard<std::mutex> lock(*mutex);
    return model->Segment(bgr);
  }
};

PySegmenter LoadSegmenter(const std::string& path, int threads) {
  if (threads < 0) throw twin::InputError("threads must be >= 0");
  PySegmenter s;
  s.path = path;
  s.model =
      std::make_shared<twin::pipeline::Segmenter>(twin::pipeline::Segmenter::Load(path, threads));
  return s;
}

// Class ids of an RGB image, the GIL released while the model runs.
py::array SegmentArray(const PySegmenter& s, const py::array& image) {
  const cv::Mat bgr = Image8(image, "image");
  cv::Mat labels;
  {
    py::gil_scoped_release release;
    labels = s.Segment(bgr);
  }
  return MatArray<uint8_t>(labels);
}

PySegmenter SegmenterArg(const py::object& model) {
  if (py::isinstance<PySegmenter>(model)) return model.cast<PySegmenter>();
  if (model.is_none())
    return LoadSegmenter(twin::validation::DefaultAsset("assets/locate/model.pt").string(), 0);
  return LoadSegmenter(py::str(model).cast<std::string>(), 0);
}

// A dataset sample's one view as a dict of arrays (the files' pixels; each its own buffer, so
// writable, as torch.from_numpy wants) and its names; the meta as JSON text beside it.
py::dict SampleDict(const cv::Mat& bgr, const cv::Mat& labels, const cv::Mat& depth, int index,
                    const std::string& split, const std::string& name) {
  py::dict d;
  d["image"] = Rgb(bgr, true);
  d["labels"] = MatArray<uint8_t>(labels.clone(), true);
  d["depth"] = MatArray<float>(depth.clone(), true);
  d["index"] = index;
  d["split"] = split;
  d["name"] = name;
  return d;
}

// What `dataset` makes, sample by sample in memory.
class DatasetGenerator {
 public:
  DatasetGenerator(const std::string& config, const std::string& specimens, int threads)
      : config_(twin::sim::LoadDatasetConfig(config)), specimens_(specimens), threads_(threads) {
    if (threads < 0) throw twin::InputError("threads must be >= 0");
  }
  bool IsTest(int index) const { return twin::sim::IsTestSample(config_, index); }
  std::vector<std::string> Views() const {
    if (config_.view == "both") return {"left", "right"};
    return {config_.view};
  }
  void MakeSpecimens() const {
    py::gil_scoped_release release;
    twin::validation::MakeStrainSpecimens(config_, specimens_, [](const std::string&) {});
  }
  twin::validation::DatasetSampleData Make(int index) const {
    return twin::validation::MakeDatasetSample(
        config_, index, specimens_, std::optional<int>(threads_), [](const std::string&) {});
  }

 private:
  twin::sim::DatasetConfig config_;
  std::filesystem::path specimens_;
  int threads_;
};

void BindBench(py::module_& m) {
  py::class_<PyFrame>(m, "Frame", R"(One rendered stereo frame and its exact ground truth.

left, right: H x W x 3 uint8, RGB. depth_left, depth_right: H x W float32, z of the surface point
in that camera's frame (mm), NaN where nothing was hit. disparity, vparallax: H x W float32 of the
left view's pixels, x_left - x_right and y_right - y_left (px), NaN where the point is not seen by
both. normals, normals_right: H x W x 3 float32 unit normals in the left (right) camera's frame.
labels_left, labels_right: H x W uint8 class ids (0: nothing hit). cameras: {"left": {"K" 3x3,
"dist" [k1, k2, p1, p2, k3], "size" (w, h)}, "right": ..., "right_from_left": 4x4 (mm)}. poses:
{object name: 4x4 cam_left_from_object (mm)}.)")
      .def_readonly("index", &PyFrame::index)
      .def_readonly("left", &PyFrame::left)
      .def_readonly("right", &PyFrame::right)
      .def_readonly("depth_left", &PyFrame::depth_left)
      .def_readonly("depth_right", &PyFrame::depth_right)
      .def_readonly("disparity", &PyFrame::disparity)
      .def_readonly("vparallax", &PyFrame::vparallax)
      .def_readonly("normals", &PyFrame::normals)
      .def_readonly("normals_right", &PyFrame::normals_right)
      .def_readonly("labels_left", &PyFrame::labels_left)
      .def_readonly("labels_right", &PyFrame::labels_right)
      .def_readonly("cameras", &PyFrame::cameras)
      .def_readonly("poses", &PyFrame::poses)
      .def("__repr__", [](const PyFrame& f) {
        return "<mscs_twin.Frame " + std::to_string(f.index) + " " +
               std::to_string(f.left.shape(1)) + "x" + std::to_string(f.left.shape(0)) + ">";
      });

  py::class_<Bench>(m, "Bench", R"(A scene and its renderer. Frames are byte-identical to the
files `mscs-twin render` writes for the same scene and overrides, for any thread count.)")
      .def_static(
          "default", [](const py::object& set) { return Bench::Default(Overrides(set)); },
          py::arg("set") = py::none(), "The built-in default scene (the dome on the plate).")
      .def_static(
          "skull_sequence",
          [](const py::object& set) { return Bench::SkullSequence(Overrides(set)); },
          py::arg("set") = py::none(), "The built-in 105-frame skull sequence.")
      .def_static(
          "from_file",
          [](const std::string& path, const py::object& set) {
            return Bench::FromFile(path, Overrides(set));
          },
          py::arg("path"), py::arg("set") = py::none(),
          "A scene YAML file; set: {\"key.path\": value} overrides, as --set.")
      .def_static(
          "from_yaml",
          [](const std::string& text, const py::object& set) {
            return Bench::FromString(text, Overrides(set));
          },
          py::arg("text"), py::arg("set") = py::none(), "A scene as YAML text.")
      .def("__len__", &Bench::frames)
      .def(
          "render",
          [](const Bench& b, int i) {
            twin::sim::Frame f;
            {
              // Other Python threads run while this one renders.
              py::gil_scoped_release release;
              f = b.Render(i);
            }
            return ToPython(b, std::move(f));
          },
          py::arg("i"), "Frame i (0 <= i < len(bench)) with its ground truth, as a Frame.");
}

void BindDisparity(py::module_& pipeline) {
  pipeline.def(
      "disparity",
      [](const py::array& left, const py::array& right, const py::kwargs& kw) {
        const twin::pipeline::SgbmOptions o = Sgbm(kw);
        const cv::Mat l = Image8(left, "left"), r = Image8(right, "right");
        if (l.size() != r.size() || l.type() != r.type())
          throw twin::InputError("left is " + std::to_string(l.cols) + "x" +
                                 std::to_string(l.rows) + " but right is " +
                                 std::to_string(r.cols) + "x" + std::to_string(r.rows) +
                                 (l.type() != r.type() ? " (or of another kind)" : ""));
        cv::Mat d;
        {
          py::gil_scoped_release release;
          d = twin::pipeline::ComputeDisparity(l, r, o);
        }
        return MatArray<float>(d);
      },
      py::arg("left"), py::arg("right"),
      R"(SGBM disparity of a stereo pair (H x W x 3 uint8 RGB, or H x W grey), as `mscs-twin
disparity`: H x W float32 x_left - x_right (px), NaN where none was found. Keyword options are
SgbmOptions' fields: min_disparity=-24, num_disparities=48, block_size=3, p1, p2 (0: 8 and 32
block^2), uniqueness_ratio=10, speckle_window=150, speckle_range=1, disp12_max_diff=1,
mode="3way", highpass_sigma_px=0, refine=True, refine_window=9, refine_iterations=2,
refine_offset=False, consistency_max_dn=0, consistency_sigma_px=2, fill_invalid=False,
full_width=False.)");
}

void BindScore(py::module_& score) {
  score.def(
      "disparity",
      [](const PyFrame& f, const py::array& estimate, const std::string& sign) {
        twin::validation::DisparitySign s = twin::validation::DisparitySign::kLeftMinusRight;
        if (sign == "right-minus-left") {
          s = twin::validation::DisparitySign::kRightMinusLeft;
        } else if (sign != "left-minus-right") {
          throw twin::InputError("sign: '" + sign +
                                 "' is not left-minus-right or right-minus-left");
        }
        const cv::Mat e = FloatImage(estimate, "estimate");
        return JsonToPython(twin::validation::ToJson(ScoreDisparity(f.Truth(), e, s)));
      },
      py::arg("frame"), py::arg("estimate"), py::arg("sign") = "left-minus-right",
      R"(A disparity map (H x W float, px, the left view's pixels; NaN or inf: no estimate) against
the frame's exact disparity: bad-0.5/1/2 px, RMSE, median, valid fraction, as a dict.)");
  score.def(
      "depth",
      [](const PyFrame& f, const py::array& estimate, const std::string& depth_frame,
         const py::object& remove_offset) {
        const twin::validation::DepthFrame d = twin::validation::ParseDepthFrame(depth_frame);
        // As `score depth`: the median error is removed by default in the lm frame only.
        const bool offset = remove_offset.is_none() ? d == twin::validation::DepthFrame::kLm
                                                    : remove_offset.cast<bool>();
        const cv::Mat e = FloatImage(estimate, "estimate");
        return JsonToPython(twin::validation::ToJson(ScoreDepthMap(f.Truth(), e, d, offset)));
      },
      py::arg("frame"), py::arg("estimate"), py::arg("depth_frame") = "cam_left",
      py::arg("remove_offset") = py::none(),
      R"(A depth map (H x W float, mm: z in cam_left, or in the linear model's frame with
depth_frame="lm") against the frame's exact depth: bad-0.05/0.1/0.2 mm, RMSE, median, as a dict.
remove_offset: take out the median error first (default: only for "lm", as `score depth`).)");

  score.def(
      "depth_cloud",
      [](const PyFrame& f, const py::object& cloud, bool remove_offset) {
        const twin::io::ColoredCloud c = CloudFromPython(cloud, "cloud");
        return JsonToPython(twin::validation::ToJson(ScoreDepthCloud(f.Truth(), c, remove_offset)));
      },
      py::arg("frame"), py::arg("cloud"), py::arg("remove_offset") = false,
      R"(A cloud (read_ply's dict, cam_left frame, mm) against the frame's exact depth, as `score
depth --estimate cloud.ply`: each point projected into the left view and its z compared with
the surface's there; bad-0.05/0.1/0.2 mm, RMSE, median, as a dict.)");
  score.def(
      "segmentation",
      [](const PyFrame& f, const py::array& labels) {
        const cv::Mat l = Labels8(labels, "labels");
        return JsonToPython(twin::validation::ToJson(ScoreSegmentation(f.Truth(), l)));
      },
      py::arg("frame"), py::arg("labels"),
      R"(Class ids of the left view (H x W uint8) against the frame's exact labels: IoU per class
(None where a class is in neither) and their mean, as a dict.)");
  score.def(
      "registration",
      [](const PyFrame& f, const py::object& estimate, const std::string& model_dir,
         const std::string& specimen_dir, const std::string& object) {
        const Eigen::Isometry3d e = Transform(estimate, "estimate");
        const twin::validation::SkullPoseScorer scorer(model_dir, specimen_dir);
        const Eigen::Isometry3d& truth = f.Truth().CamLeftFrom(object);
        return JsonToPython(twin::validation::PoseScoreJson(scorer.InCamLeft(e, truth)));
      },
      py::arg("frame"), py::arg("estimate"), py::arg("model_dir"), py::arg("specimen_dir") = "",
      py::arg("object") = "skull",
      R"(A pose estimate (4 x 4 cam_left_from_model, mm) of the skull model in model_dir (a
`mscs-twin skull` folder) against the frame's exact pose of `object`: e_t_mm, e_r_deg, bregma_mm,
lambda_mm and rim_mm, as `score registration` lists them per frame. specimen_dir: the rendered
skull's folder when the model is another skull (a template).)");
}

void BindFiles(py::module_& m) {
  m.def(
      "exact_pinhole_calibration",
      [](const PyFrame& f, const std::string& path, const py::object& zero_disparity_at) {
        cv::Vec3d at;
        if (zero_disparity_at.is_none()) {
          // On the left optical axis at the median depth the frame sees.
          std::vector<double> z;
          const cv::Mat& depth = f.frame->left().depth_mm;
          for (auto it = depth.begin<float>(); it != depth.end<float>(); ++it)
            if (std::isfinite(*it)) z.push_back(*it);
          if (z.empty()) throw twin::InputError("the frame sees no surface");
          at = {0, 0, twin::validation::report::Median(std::move(z))};
        } else {
          const auto v = zero_disparity_at.cast<std::vector<double>>();
          if (v.size() != 3) throw twin::InputError("zero_disparity_at: expected (x, y, z) in mm");
          at = {v[0], v[1], v[2]};
        }
        twin::pipeline::WritePinholeStereo(
            path,
            twin::validation::ExactPinhole(twin::validation::RigCameras::Of(f.bench->rig()), at));
      },
      py::arg("frame"), py::arg("path"), py::arg("zero_disparity_at") = py::none(),
      R"(Writes the pinhole calibration (`calibrate pinhole`'s file) of the frame's exact cameras,
rectified as `calibrate pinhole` rectifies, zero disparity at zero_disparity_at (cam_left, mm;
default: on the left optical axis at the frame's median depth). pipeline.reconstruct with it
measures the stereo matching alone, without a calibration's errors.)");
  m.def(
      "read_ply",
      [](const std::string& path) { return CloudToPython(twin::pipeline::ReadPly(path)); },
      py::arg("path"),
      R"(A PLY point cloud as {"points": N x 3 float32 (mm), "colors": N x 3 uint8 RGB, "labels":
N uint8 (when the file has them)}.)");
  m.def(
      "write_ply",
      [](const std::string& path, const py::object& cloud) {
        twin::io::WritePly(path, CloudFromPython(cloud, "cloud"));
      },
      py::arg("path"), py::arg("cloud"),
      "Writes a cloud dict (read_ply's) as binary PLY, atomically.");
}

void BindModels(py::module_& m) {
  py::class_<PyRegistration>(m, "Registration", R"(A registration's outcome. target_from_source:
4 x 4 (mm), model coordinates into the cloud's frame. success: verified (fitness and RMSE
within bounds, no rival pose). ambiguous: two poses both verified (json has both). json: what
`mscs-twin register` prints, the settings it used and the verification's figures.)")
      .def_readonly("success", &PyRegistration::success)
      .def_readonly("ambiguous", &PyRegistration::ambiguous)
      .def_readonly("reason", &PyRegistration::reason)
      .def_readonly("target_from_source", &PyRegistration::target_from_source)
      .def_readonly("fitness", &PyRegistration::fitness)
      .def_readonly("inlier_rmse_mm", &PyRegistration::inlier_rmse_mm)
      .def_readonly("json", &PyRegistration::json)
      .def("__bool__", [](const PyRegistration& r) { return r.success; })
      .def("__repr__", [](const PyRegistration& r) {
        return std::string("<mscs_twin.Registration ") +
               (r.success     ? "success"
                : r.ambiguous ? "ambiguous"
                              : "failed") +
               " fitness " + std::to_string(r.fitness) + ">";
      });

  py::class_<PySegmenter>(m, "Segmenter", R"(A segmenter model (`mscs-twin train-seg`'s .pt with
its .json), loaded once. Calls from several threads are serialised.)")
      .def(py::init(&LoadSegmenter), py::arg("path"), py::arg("threads") = 0)
      .def_readonly("path", &PySegmenter::path)
      .def("segment", &SegmentArray, py::arg("image"),
           "Class ids (H x W uint8) of an H x W x 3 uint8 RGB image.");
}

void BindSegmentation(py::module_& pipeline) {
  pipeline.def(
      "segment",
      [](const py::array& image, const py::object& model) {
        return SegmentArray(SegmenterArg(model), image);
      },
      py::arg("image"), py::arg("model"),
      R"(Class ids (H x W uint8) of an H x W x 3 uint8 RGB image by a segmenter (a Segmenter, or
the path of a model file), as `mscs-twin segment`.)");
  pipeline.def(
      "locate",
      [](const py::array& image, const py::object& pixel_um, const py::object& model) {
        std::optional<double> px;
        if (!pixel_um.is_none()) {
          px = pixel_um.cast<double>();
          if (!(*px >= 0.1 && *px <= 1000))
            throw twin::InputError("pixel_um must be in [0.1, 1000], got " +
                                   py::str(pixel_um).cast<std::string>());
        }
        const PySegmenter s = SegmenterArg(model);
        const cv::Mat bgr = Image8(image, "image");
        if (bgr.channels() != 3) throw twin::InputError("image: expected H x W x 3 (RGB)");
        twin::pipeline::LocateResult r;
        {
          py::gil_scoped_release release;
          std::lock_guard<std::mutex> lock(*s.mutex);
          r = twin::pipeline::Locate(bgr, px, *s.model, twin::pipeline::LocateOptions());
        }
        return JsonToPython(twin::validation::LocateResultJson(r));
      },
      py::arg("image"), py::arg("pixel_um") = py::none(), py::arg("model") = py::none(),
      R"(Bregma and lambda in an RGB image of an exposed skull, as `mscs-twin locate --json`:
success, bregma_px and lambda_px (input pixels) when found, confidences, the sutures' pixels;
reason when not found (a point is never guessed). pixel_um: the image's scale at the skull (µm a
pixel; None: searched for). model: a Segmenter or a model path (None: assets/locate/model.pt).)");
}

void BindReconstruct(py::module_& pipeline) {
  pipeline.def(
      "reconstruct",
      [](const py::array& left, const py::array& right, const std::string& calibration,
         const py::object& labels, const py::object& segment_model, bool compensate,
         const py::kwargs& kw) {
        const twin::pipeline::SgbmOptions o = Sgbm(kw);
        twin::validation::ReconstructInputs in;
        in.compensate = compensate;
        if (!segment_model.is_none() && !labels.is_none())
          throw twin::InputError("give labels or segment_model, not both");
        std::optional<PySegmenter> seg;
        cv::Mat given;
        if (!segment_model.is_none()) seg = SegmenterArg(segment_model);
        if (!labels.is_none()) given = Labels8(labels, "labels");
        if (seg || !given.empty()) {
          in.labels = [&seg, &given](const cv::Mat& image) {
            return seg ? seg->model->Segment(image) : given;
          };
        }
        const cv::Mat l = Image8(left, "left"), r = Image8(right, "right");
        twin::validation::Reconstruction rec;
        {
          py::gil_scoped_release release;
          std::unique_lock<std::mutex> lock;
          if (seg) lock = std::unique_lock<std::mutex>(*seg->mutex);
          rec = twin::validation::Reconstruct(l, r, calibration, o, in);
        }
        py::dict d;
        d["kind"] = rec.kind;
        d["cloud"] = CloudToPython(rec.cloud);
        d["disparity"] = MatArray<float>(rec.disparity);
        if (!rec.depth_lm.empty()) d["depth_lm"] = MatArray<float>(rec.depth_lm);
        if (!rec.rectified_from_left.empty()) {
          Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
          for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) t.linear()(i, j) = rec.rectified_from_left.at<double>(i, j);
          d["rectified_from_left"] = Matrix4(t);
        }
        if (!rec.labels.empty()) {
          d["labels"] = MatArray<uint8_t>(rec.labels);
          d["cloud_b"] = CloudToPython(rec.cloud_b);
        }
        return d;
      },
      py::arg("left"), py::arg("right"), py::arg("calibration"), py::arg("labels") = py::none(),
      py::arg("segment_model") = py::none(), py::arg("compensate") = true,
      R"(3-D points of a stereo pair (H x W x 3 uint8 RGB, or grey), as `mscs-twin reconstruct`.
calibration: a file of `calibrate linear` (the paper's linear model: points in its lm frame, mm)
or `calibrate pinhole` (points in the rectified left camera's frame, mm). Returns {"kind",
"cloud" (read_ply's dict), "disparity" (H x W float32 px, NaN invalid), "depth_lm" (linear:
H x W float32 z_lm, mm), "rectified_from_left" (pinhole: 4 x 4, the cloud's frame from
cam_left's)} and, with labels (H x W uint8 class ids of the left view) or
segment_model (a Segmenter or a model path), "labels" and "cloud_b" (the feature points,
desheared lm frame). Keyword options: the SGBM options of pipeline.disparity.)");
}

void BindRegister(py::module_& pipeline) {
  pipeline.def(
      "register",
      [](const py::object& cloud, const py::object& model, const py::kwargs& kw) {
        const twin::pipeline::RegistrationOptions o =
            twin::validation::cli::RegistrationOptionsFromFlags(Flags(kw));
        const twin::io::ColoredCloud target = CloudFromPython(cloud, "cloud");
        const twin::io::ColoredCloud source = CloudFromPython(model, "model");
        twin::pipeline::RegistrationResult r;
        {
          py::gil_scoped_release release;
          std::unique_ptr<twin::pipeline::PreparedModel> prepared;
          try {
            prepared = std::make_unique<twin::pipeline::PreparedModel>(source, o.model);
          } catch (const twin::InputError& e) {
            throw twin::InputError(std::string("model: ") + e.what());
          }
          r = twin::pipeline::Register(*prepared, target, o);
        }
        PyRegistration p;
        p.success = r.success;
        p.ambiguous = r.ambiguous;
        p.reason = r.reason;
        p.target_from_source = Matrix4(r.target_from_source);
        p.fitness = r.fitness;
        p.inlier_rmse_mm = r.inlier_rmse_mm;
        p.json = JsonToPython(twin::validation::RegistrationResultJson(r, o));
        return p;
      },
      py::arg("cloud"), py::arg("model"),
      R"(Registers a model cloud (source) to a cloud (target), as `mscs-twin register`: RANSAC over
descriptor correspondences, colored ICP, then a verification. Clouds are read_ply's dicts (mm).
Keyword options are register's flags, dashes as underscores: method="R+Cs", ransac_iterations=
2000, seed=3, constrain=True, nominal_rotation_deg=(180, 0, 0), roi_mm=(x, y, z, r), geometric=True,
... (`mscs-twin register --help`). Returns a Registration.)");
}

void BindDataset(py::module_& m) {
  py::class_<DatasetGenerator>(m, "_DatasetGenerator")
      .def(py::init<const std::string&, const std::string&, int>(), py::arg("config"),
           py::arg("specimens"), py::arg("threads") = 0)
      .def("is_test", &DatasetGenerator::IsTest)
      .def("views", &DatasetGenerator::Views)
      .def("make_specimens", &DatasetGenerator::MakeSpecimens)
      .def("sample", [](const DatasetGenerator& g, int index) {
        twin::validation::DatasetSampleData d;
        {
          py::gil_scoped_release release;
          d = g.Make(index);
        }
        py::list views;
        for (const twin::validation::DatasetView& w : d.views)
          views.append(SampleDict(w.bgr, w.labels, w.depth_mm, index, d.split, w.name));
        return py::make_tuple(views, JsonToPython(d.meta));
      });
  m.def(
      "_read_dataset_view",
      [](const std::string& image, const std::string& annotation, const std::string& depth) {
        cv::Mat bgr, labels, z;
        {
          py::gil_scoped_release release;
          bgr = twin::io::ReadImage(image, cv::IMREAD_COLOR);
          labels = twin::io::ReadImage(annotation);
          z = twin::io::ReadImage(depth);
        }
        if (labels.type() != CV_8UC1)
          throw twin::InputError(annotation + ": not an 8-bit class-id image");
        if (z.type() != CV_32FC1) throw twin::InputError(depth + ": not a float32 depth map");
        if (labels.size() != bgr.size() || z.size() != bgr.size())
          throw twin::InputError(image + ": its labels or depth map have another size");
        return py::make_tuple(Rgb(bgr, true), MatArray<uint8_t>(labels, true),
                              MatArray<float>(z, true));
      },
      py::arg("image"), py::arg("annotation"), py::arg("depth"));
}

}  // namespace

PYBIND11_MODULE(_core, m) {
  m.doc() = "The MSCS digital twin's bench: scenes rendered to NumPy arrays with exact truth.";
  py::register_exception<twin::InputError>(m, "InputError", PyExc_ValueError);
  BindBench(m);
  py::module_ pipeline = m.def_submodule(
      "pipeline", "The pipeline's steps on NumPy arrays, as the commands run them.");
  BindDisparity(pipeline);
  py::module_ score = m.def_submodule(
      "score", "An estimate against a frame's exact truth: the figures of `mscs-twin score`.");
  BindScore(score);
  BindFiles(m);
  BindModels(m);
  BindSegmentation(pipeline);
  BindReconstruct(pipeline);
  BindRegister(pipeline);
  BindDataset(m);
}
