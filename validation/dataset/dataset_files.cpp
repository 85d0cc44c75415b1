// `mscs-twin dataset`'s work, for the command line and the Python package: dataset_files.hpp says
// what it reads and writes.
#include "validation/dataset/dataset_files.hpp"

#include <chrono>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "sim/camera.hpp"
#include "sim/dataset.hpp"
#include "sim/frame_io.hpp"
#include "sim/renderer.hpp"
#include "sim/rig.hpp"
#include "sim/scene.hpp"
#include "validation/scene_args.hpp"
#include "validation/specimens/skull_files.hpp"
#include "validation/sweep/slurm.hpp"
#include "validation/sweep/sweep.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
namespace {

// The JPEG round trip a camera or a frame grabber applies; PNG keeps its result losslessly.
std::string JpegBytes(const cv::Mat& bgr, int quality) {
  std::vector<uchar> buf;
  cv::imencode(".jpg", bgr, buf, {cv::IMWRITE_JPEG_QUALITY, quality});
  return std::string(buf.begin(), buf.end());
}

nlohmann::json ClassTable() {
  nlohmann::json classes = nlohmann::json::array();
  for (const io::LabelClass& c : io::LabelTable()) {
    const auto rgb = io::LabelColor8(c.id);
    classes.push_back({{"id", c.id}, {"name", c.name}, {"color_rgb8", {rgb[0], rgb[1], rgb[2]}}});
  }
  return classes;
}

// Whether the surface the camera sees at pixel `px` is the point (camera frame, mm) itself.
bool SeenAt(const cv::Mat& depth_mm, const Eigen::Vector2d& px, const Eigen::Vector3d& p_in_cam,
            double tolerance_mm) {
  const int x = static_cast<int>(std::lround(px.x())), y = static_cast<int>(std::lround(px.y()));
  if (x < 0 || y < 0 || x >= depth_mm.cols || y >= depth_mm.rows) return false;
  const float z = depth_mm.at<float>(y, x);
  return std::isfinite(z) && std::abs(z - p_in_cam.z()) <= tolerance_mm;
}

// The exact pixels of the specimen's bregma and lambda in one view (distorted, as rendered), the
// pixel's size at bregma, whether each point is in view and unoccluded, and a point on the
// head's coat where a head is seen (for `experiment colour`).
void AddLandmarkPixels(const sim::Scene& scene, const sim::Frame& frame, const sim::Intrinsics& in,
                       const Eigen::Isometry3d& cam_from_left, const cv::Mat& depth_mm,
                       nlohmann::json* view) {
  for (size_t i = 0; i < scene.objects.size(); ++i) {
    const sim::SceneObject& o = scene.objects[i];
    const Eigen::Isometry3d cam_from_object = cam_from_left * frame.cam_left_from_object[i];
    for (const auto& [name, p] : o.landmarks) {
      const bool skull_point = o.name == "skull" && (name == "bregma" || name == "lambda");
      const bool fur_point = o.name == "head" && name == "fur";
      if (!skull_point && !fur_point) continue;
      const Eigen::Vector3d q = cam_from_object * p;
      Eigen::Vector2d px;
      if (!sim::ProjectToPixel(in, q, &px)) continue;
      // The grooves put bregma and lambda up to a groove's depth below the surface around them.
      const bool seen = SeenAt(depth_mm, px, q, skull_point ? 0.15 : 0.6);
      if (fur_point) {
        if (seen) (*view)["fur_px"] = {px.x(), px.y()};
        continue;
      }
      (*view)[name + "_px"] = {px.x(), px.y()};
      (*view)[name + "_visible"] = seen;
      if (name == "bregma") (*view)["pixel_um"] = q.z() / in.fx_px * 1000;
    }
  }
}

// dataset.json over every finished sample in the folder (its own and other shards').
size_t WriteIndex(const fs::path& dir, const sim::DatasetConfig& c, int count) {
  std::map<std::string, nlohmann::json> samples;
  if (fs::is_directory(dir / "meta")) {
    for (const fs::directory_entry& e : fs::directory_iterator(dir / "meta")) {
      if (e.path().extension() == ".json" && e.path().filename().string()[0] != '.')
        samples[e.path().stem().string()] = io::ReadJson(e.path());
    }
  }
  nlohmann::json j;
  j["config"] = fs::path(c.source).filename().string();
  j["seed"] = c.seed;
  j["count"] = count;
  j["present"] = samples.size();
  j["layout"] =
      "keras image-segmentation: images_prepped_<split>/<stem>.png|jpg with "
      "annotations_prepped_<split>/<stem>.png (class ids); <stem>_depth.tiff beside each "
      "image: float32 z in that camera's frame, mm, NaN where no surface";
  j["classes"] = ClassTable();
  nlohmann::json list = nlohmann::json::array();
  for (auto& [stem, s] : samples) list.push_back(std::move(s));
  j["samples"] = std::move(list);
  io::WriteJsonAtomic(dir / "dataset.json", j);
  return samples.size();
}

// The strains' specimens, made once per folder (as `mscs-twin skull --ct` makes them).
fs::path StrainFolder(const fs::path& specimens, const sim::DatasetConfig& c,
                      const std::string& strain, const Log& log) {
  const fs::path dir = specimens / strain;
  if (!fs::exists(dir / "specimen.json")) {
    log(fmt::format("dataset: making the {} specimen from its micro-CT", strain));
    SkullArgs s;
    s.out_dir = dir;
    s.ct = c.ct_dir / (strain + ".nii.gz");
    s.landmarks = c.ct_dir / (strain + ".mrk.json");
    s.bregma_id = c.bregma_id;
    s.lambda_id = c.lambda_id;
    RunSkull(s, [](const std::string&) {});
  }
  return dir;
}

// The samples still to make must fit on the output's disk: per view an 8-bit colour image, its
// labels and a float depth map (at most 8 bytes a pixel) and the meta.
void CheckDatasetDisk(const DatasetArgs& a, const sim::DatasetConfig& c, int shard, int shards) {
  const auto [w, h] = sim::DatasetImageSize(c);
  const double per_sample = (c.view == "both" ? 2 : 1) * 8.0 * w * h + 8192;
  double samples = std::ceil(static_cast<double>(a.count - shard) / shards);
  if (a.resume && fs::is_directory(a.out_dir / "meta")) {
    for ([[maybe_unused]] const fs::directory_entry& e : fs::directory_iterator(a.out_dir / "meta"))
      samples -= 1;
  }
  samples = std::max(samples, 0.0);
  io::CheckFreeDisk(a.out_dir, samples * per_sample,
                    fmt::format("dataset: {:.0f} samples of {}x{}", samples, w, h),
                    io::HumanBytes(per_sample) + " a sample");
}

}  // namespace

void MakeStrainSpecimens(const sim::DatasetConfig& c, const fs::path& specimens, const Log& log) {
  if (!(c.ct_fraction > 0)) return;
  std::set<std::string> strains(c.train.strains.begin(), c.train.strains.end());
  strains.insert(c.test.strains.begin(), c.test.strains.end());
  for (const std::string& s : strains) StrainFolder(specimens, c, s, log);
}

void SubmitDatasetSlurm(const DatasetArgs& a, const slurm::SlurmOptions& so, const Log& log) {
  const sim::DatasetConfig c = sim::LoadDatasetConfig(a.config);
  if (a.count < 1) throw InputError(fmt::format("--count must be >= 1, got {}", a.count));
  if (a.shard != "0/1") throw InputError("dataset: --slurm makes its own shards; drop --shard");
  if (a.out_dir.empty()) throw InputError("--out is required");
  slurm::CheckSlurmOptions(so);
  if (!a.resume && fs::is_directory(a.out_dir / "meta") && !fs::is_empty(a.out_dir / "meta"))
    throw InputError(
        fmt::format("{} holds a dataset already: --resume continues it, or give another --out",
                    a.out_dir.string()));
  // Every task writes onto the same (shared) disk: all the samples must fit before any task runs.
  CheckDatasetDisk(a, c, 0, 1);
  io::CreateOutputFolder(a.out_dir);
  // The specimens before the array: its tasks share the folder and must not race to make them.
  MakeStrainSpecimens(c, a.out_dir / "specimens", log);
  const fs::path out = fs::absolute(a.out_dir);
  const std::string self = slurm::SelfPath().string(), config = fs::absolute(a.config).string(),
                    count = std::to_string(a.count);
  slurm::SlurmJob j;
  j.name = "mscs-dataset";
  j.dir = out / "slurm";
  j.options = so;
  j.task_command = {self,       "dataset",   "--config",   config,    "--count",
                    count,      "--out",     out.string(), "--shard", "{task}/{tasks}",
                    "--resume", "--threads", "{cpus}"};
  // Unsharded and resuming: makes what a task left undone, cleans up, writes dataset.json.
  j.merge_command = {self,    "dataset",    "--config", config,      "--count", count,
                     "--out", out.string(), "--resume", "--threads", "{cpus}"};
  slurm::SubmitSlurm(j, log);
}

DatasetSampleData MakeDatasetSample(const sim::DatasetConfig& c, int index,
                                    const fs::path& specimens, std::optional<int> threads,
                                    const Log& log) {
  const sim::DatasetSample s = sim::DrawDatasetSample(
      c, index, [&](const std::string& strain) { return StrainFolder(specimens, c, strain, log); });
  const sim::Scene scene =
      sim::ParseScene(s.scene_yaml, fmt::format("{} (sample {})", c.source, index),
                      c.base_scene.parent_path(), WithThreads({}, threads));
  auto renderer = sim::MakeRenderer(scene);
  const sim::Frame frame = renderer->Render(0);
  const sim::StereoRig& rig = renderer->rig();
  const nlohmann::json cameras = sim::CamerasJson(rig);
  size_t skull = 0;
  while (scene.objects[skull].name != "skull") ++skull;
  DatasetSampleData d;
  d.split = s.test ? "test" : "train";
  d.stem = fmt::format("{:06d}", index);
  const char* views[2] = {"left", "right"};
  nlohmann::json meta_views = nlohmann::json::array();
  for (int v = 0; v < 2; ++v) {
    if (c.view != "both" && c.view != views[v]) continue;
    DatasetView out;
    out.name = c.view == "both" ? d.stem + (v == 0 ? "_l" : "_r") : d.stem;
    const sim::CameraImages& im = frame.camera[v];
    cv::Mat rgb = im.rgb;
    if (s.blur_px > 0) cv::GaussianBlur(im.rgb, rgb, cv::Size(), s.blur_px);
    out.jpeg = JpegBytes(rgb, s.jpeg_quality);
    out.image_file = out.name + (c.image_format == "jpeg" ? ".jpg" : ".png");
    out.bgr = cv::imdecode(
        cv::Mat(1, static_cast<int>(out.jpeg.size()), CV_8U, const_cast<char*>(out.jpeg.data())),
        cv::IMREAD_COLOR);
    if (c.image_format != "jpeg") out.jpeg.clear();
    out.labels = im.labels;
    out.depth_mm = im.depth_mm;
    const Eigen::Isometry3d cam_from_left =
        v == 0 ? Eigen::Isometry3d::Identity() : rig.right_from_left();
    const Eigen::Isometry3d cam_from_skull = cam_from_left * frame.cam_left_from_object[skull];
    nlohmann::json view = {{"view", views[v]},
                           {"image", out.image_file},
                           {"annotation", out.name + ".png"},
                           {"depth", out.name + "_depth.tiff"},
                           {"camera", cameras[views[v]]},
                           {"cam_from_skull", geom::MatrixJson(cam_from_skull.matrix())}};
    AddLandmarkPixels(scene, frame, rig.intrinsics(static_cast<sim::Side>(v)), cam_from_left,
                      im.depth_mm, &view);
    meta_views.push_back(view);
    d.views.push_back(std::move(out));
  }
  d.meta = {{"stem", d.stem},
            {"index", index},
            {"split", d.split},
            {"specimen", s.specimen},
            {"scene_seed", s.scene_seed},
            {"jpeg_quality", s.jpeg_quality},
            {"views", meta_views}};
  if (s.procedural_seed >= 0) d.meta["procedural_seed"] = s.procedural_seed;
  if (!s.strain.empty()) d.meta["strain"] = s.strain;
  return d;
}

int RunDataset(const DatasetArgs& a, const Log& log) {
  const sim::DatasetConfig c = sim::LoadDatasetConfig(a.config);
  if (a.count < 1) throw InputError(fmt::format("--count must be >= 1, got {}", a.count));
  int shard = 0, shards = 1;
  sweep::ParseShard(a.shard, &shard, &shards);
  if (a.threads && *a.threads < 0) throw InputError("--threads must be >= 0");
  if (a.out_dir.empty()) throw InputError("--out is required");
  if (!a.resume && fs::is_directory(a.out_dir / "meta") && !fs::is_empty(a.out_dir / "meta")) {
    throw InputError(
        fmt::format("{} holds a dataset already: --resume continues it, or give another --out",
                    a.out_dir.string()));
  }
  CheckDatasetDisk(a, c, shard, shards);
  io::CreateOutputFolder(a.out_dir);
  const char* splits[2] = {"train", "test"};
  for (const char* s : splits) {
    for (const char* kind : {"images_prepped_", "annotations_prepped_"})
      fs::create_directories(a.out_dir / (std::string(kind) + s));
  }
  fs::create_directories(a.out_dir / "meta");
  if (a.resume && shards == 1) {
    // A killed run may leave the temporary files of its atomic writes: never samples, only junk.
    // Shards may be writing into this folder at once (a Slurm array): only an unsharded run,
    // such as the merge job, cleans up.
    for (const fs::directory_entry& d : fs::directory_iterator(a.out_dir)) {
      if (!d.is_directory()) continue;
      for (const fs::directory_entry& e : fs::directory_iterator(d.path())) {
        if (e.is_regular_file() && e.path().filename().string().find(".tmp.") != std::string::npos)
          fs::remove(e.path());
      }
    }
  }

  std::vector<int> todo;
  int kept = 0;
  for (int i = shard; i < a.count; i += shards) {
    const std::string stem = fmt::format("{:06d}", i);
    if (fs::exists(a.out_dir / "meta" / (stem + ".json"))) {
      ++kept;
    } else {
      todo.push_back(i);
    }
  }
  if (kept) log(fmt::format("dataset: {} samples kept from an earlier run", kept));
  const auto t0 = std::chrono::steady_clock::now();
  auto last_line = t0;
  int made = 0;
  for (int index : todo) {
    const DatasetSampleData d =
        MakeDatasetSample(c, index, a.out_dir / "specimens", a.threads, log);
    const fs::path images = a.out_dir / ("images_prepped_" + d.split),
                   labels = a.out_dir / ("annotations_prepped_" + d.split);
    for (const DatasetView& v : d.views) {
      if (c.image_format == "jpeg") {
        io::WriteFileAtomic(images / v.image_file, v.jpeg);
      } else {
        io::WritePng(images / v.image_file, v.bgr);
      }
      io::WritePng(labels / (v.name + ".png"), v.labels);
      io::WriteFloatTiff(images / (v.name + "_depth.tiff"), v.depth_mm);
    }
    const std::string& stem = d.stem;
    const nlohmann::json& meta = d.meta;
    io::WriteJsonAtomic(a.out_dir / "meta" / (stem + ".json"), meta);
    ++made;

    const auto now = std::chrono::steady_clock::now();
    const double elapsed = std::chrono::duration<double>(now - t0).count();
    const double per = elapsed / made;
    const int total = static_cast<int>(todo.size());
    const std::string eta = Duration(per * (total - made));
    if (a.progress_bar) {
      const int width = 30, filled = width * made / total;
      std::cerr << fmt::format("\rdataset [{}{}] {}/{} {:.2f} s/sample, {} left ",
                               std::string(filled, '#'), std::string(width - filled, '.'), made,
                               total, per, eta)
                << (made == total ? "\n" : "") << std::flush;
    } else if (made == total || std::chrono::duration<double>(now - last_line).count() >= 30 ||
               made % std::max(1, total / 20) == 0) {
      last_line = now;
      log(fmt::format("dataset: {}/{} samples ({:.2f} s each, {} left)", made, total, per, eta));
    }
  }
  const size_t present = WriteIndex(a.out_dir, c, a.count);
  log(fmt::format("dataset: {} made, {} of {} samples in {} (dataset.json)", made, present, a.count,
                  a.out_dir.string()));
  return made;
}

}  // namespace twin::validation
