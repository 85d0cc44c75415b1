// The segmenter's API without libtorch: options and checks, scores, the logit bias, and the
// loading of the libtorch module (torch_module.hpp) that runs the network.
#include "pipeline/segmentation/segmenter.hpp"

#include <dlfcn.h>
#include <malloc.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/segmentation/torch_module.hpp"

namespace twin::pipeline {
namespace fs = std::filesystem;

namespace detail {

nlohmann::json ConfigJson(const UNetConfig& c) {
  return {{"architecture", "unet-vgg"},
          {"classes", c.classes},
          {"base_channels", c.base_channels},
          {"levels", c.levels},
          {"max_channels", c.max_channels},
          {"first_level_convs", c.first_level_convs},
          {"half_resolution", c.half_resolution},
          {"logit_bias", c.logit_bias},
          {"mirror_classes", c.mirror_classes},
          {"input", "BGR 8-bit, RGB/255 - 0.5, padded to a multiple of 2^levels"}};
}

UNetConfig ConfigFromJson(const nlohmann::json& j, const std::string& file) {
  UNetConfig c;
  try {
    if (j.at("architecture").get<std::string>() != "unet-vgg")
      throw InputError(file + ": architecture is not unet-vgg");
    c.classes = j.at("classes").get<int>();
    c.base_channels = j.at("base_channels").get<int>();
    c.levels = j.at("levels").get<int>();
    c.max_channels = j.value("max_channels", 0);
    c.first_level_convs = j.value("first_level_convs", 2);
    c.half_resolution = j.value("half_resolution", false);
    c.logit_bias = j.value("logit_bias", std::vector<double>{});
    c.mirror_classes = j.value("mirror_classes", std::vector<int>{});
  } catch (const nlohmann::json::exception& e) {
    throw InputError(fmt::format("{}: not a segmenter sidecar ({})", file, e.what()));
  }
  c.Check();
  return c;
}

fs::path Sidecar(const fs::path& model) { return fs::path(model.string() + ".json"); }

namespace {

// The module's candidate paths, in the order Torch() tries them.
// (MSCS_TWIN_TORCH_MODULE, when set, replaces them: LoadModule.)
std::vector<fs::path> ModuleCandidates() {
  std::vector<fs::path> out;
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    // The build tree keeps programs one folder below lib/mscs_twin/; an install keeps bin/ beside
    // its library folder.
    out.push_back(exe.parent_path() / "../lib/mscs_twin" / TWIN_TORCH_MODULE_NAME);
    out.push_back(exe.parent_path() / "../" TWIN_INSTALL_LIBDIR "/mscs_twin" /
                  TWIN_TORCH_MODULE_NAME);
  }
  out.push_back(fs::path(TWIN_INSTALL_FULL_LIBDIR) / "mscs_twin" / TWIN_TORCH_MODULE_NAME);
  // Where the build tree that compiled this file put it (a project that builds this one as its
  // subdirectory keeps its programs elsewhere).
  out.push_back(fs::path(TWIN_TORCH_MODULE_BUILD_PATH));
  for (fs::path& p : out) p = p.lexically_normal();
  out.erase(std::unique(out.begin(), out.end()), out.end());  // an install to lib/ names one twice
  return out;
}

const TorchBackend* LoadModule() {
  const char* env = std::getenv("MSCS_TWIN_TORCH_MODULE");
  const bool given = env != nullptr && *env != 0;
  if (given && !fs::is_regular_file(env))
    throw InputError(fmt::format(
        "MSCS_TWIN_TORCH_MODULE '{}': no such file (the segmenter's libtorch module, {})", env,
        TWIN_TORCH_MODULE_NAME));
  std::string tried;
  for (const fs::path& p : given ? std::vector<fs::path>{env} : ModuleCandidates()) {
    if (!fs::is_regular_file(p)) {
      tried += (tried.empty() ? "" : ", ") + p.string();
      continue;
    }
    // RTLD_LOCAL: the module's copies of the project's functions stay its own.
    // An absolute path: dlopen looks a bare name up on the library path, not here.
    void* handle = dlopen(fs::absolute(p).c_str(), RTLD_NOW | RTLD_LOCAL);
    if (handle == nullptr)
      throw InputError(fmt::format("the segmenter's libtorch module {} does not load: {}",
                                   p.string(), dlerror()));
    using Abi = uint64_t (*)();
    using Entry = const TorchBackend* (*)();
    auto abi = reinterpret_cast<Abi>(dlsym(handle, "twin_segmenter_torch_abi"));
    auto entry = reinterpret_cast<Entry>(dlsym(handle, "twin_segmenter_torch_backend_v1"));
    if (abi == nullptr || entry == nullptr || abi() != kTorchModuleAbi)
      throw InputError(fmt::format(
          "{}: a segmenter module of another build of mscs-twin (its interface differs); "
          "reinstall, or point MSCS_TWIN_TORCH_MODULE at this build's",
          p.string()));
    return entry();
  }
  throw InputError(
      fmt::format("the segmenter's libtorch module {} is not installed (looked at {}); set "
                  "MSCS_TWIN_TORCH_MODULE to its path",
                  TWIN_TORCH_MODULE_NAME, tried));
}

}  // namespace

const TorchBackend& Torch() {
  // Not a function-local static: a failed load is retried (and reported) at the next call.
  static std::mutex mutex;
  static const TorchBackend* backend = nullptr;
  const std::lock_guard<std::mutex> lock(mutex);
  if (backend == nullptr) backend = LoadModule();
  return *backend;
}

}  // namespace detail

using detail::ConfigFromJson;
using detail::Sidecar;

std::vector<fs::path> SplitImages(const fs::path& data, const std::string& split, int limit) {
  const fs::path images = data / ("images_prepped_" + split);
  if (!fs::is_directory(images))
    throw InputError(fmt::format("{}: no {} (a folder written by `mscs-twin dataset`?)",
                                 data.string(), images.filename().string()));
  std::vector<fs::path> files;
  for (const fs::directory_entry& e : fs::directory_iterator(images)) {
    const std::string ext = e.path().extension().string();
    if ((ext == ".png" || ext == ".jpg") && e.path().filename().string()[0] != '.')
      files.push_back(e.path());
  }
  std::sort(files.begin(), files.end());
  if (limit >= 0 && static_cast<int>(files.size()) > limit) files.resize(limit);
  return files;
}

double WorkingScale(cv::Size size, double pixel_um, double working_pixel_um,
                    double max_megapixels) {
  const double pixels = static_cast<double>(size.width) * size.height;
  return std::min(pixel_um / working_pixel_um,
                  std::max(1.0, std::sqrt(max_megapixels * 1e6 / pixels)));
}

cv::Mat ResampleToWorkingScale(const cv::Mat& image, double k, bool labels) {
  if (k == 1) return image;
  cv::Mat out;
  cv::resize(image, out,
             cv::Size(std::max(16, static_cast<int>(std::lround(image.cols * k))),
                      std::max(16, static_cast<int>(std::lround(image.rows * k)))),
             0, 0,
             labels  ? cv::INTER_NEAREST
             : k < 1 ? cv::INTER_AREA
                     : cv::INTER_LINEAR);
  return out;
}

void UNetConfig::Check() const {
  if (classes < 2 || classes > 255)
    throw InputError(fmt::format("segmenter classes must be in [2, 255], got {}", classes));
  if (base_channels < 1 || base_channels > 256)
    throw InputError(
        fmt::format("segmenter base channels must be in [1, 256], got {}", base_channels));
  if (levels < 1 || levels > 6)
    throw InputError(fmt::format("segmenter levels must be in [1, 6], got {}", levels));
  if (max_channels < 0 || (max_channels > 0 && max_channels < base_channels))
    throw InputError(fmt::format("segmenter max channels must be 0 or >= the base channels, got {}",
                                 max_channels));
  if (first_level_convs < 1 || first_level_convs > 2)
    throw InputError(fmt::format("segmenter first-level convolutions must be 1 or 2, got {}",
                                 first_level_convs));
  if (!logit_bias.empty() && static_cast<int>(logit_bias.size()) != classes)
    throw InputError(fmt::format("segmenter logit_bias has {} values for {} classes",
                                 logit_bias.size(), classes));
  for (double b : logit_bias) {
    if (!std::isfinite(b)) throw InputError("segmenter logit_bias values must be finite");
  }
  if (!mirror_classes.empty()) {
    std::vector<int> sorted = mirror_classes, identity(classes);
    std::sort(sorted.begin(), sorted.end());
    std::iota(identity.begin(), identity.end(), 0);
    if (sorted != identity)
      throw InputError(
          fmt::format("segmenter mirror_classes must be a permutation of the {} classes; got [{}]",
                      classes, fmt::join(mirror_classes, ", ")));
  }
}

int UNetConfig::Width(int level) const {
  const int w = base_channels << level;
  return max_channels > 0 ? std::min(w, max_channels) : w;
}

void SegmenterTrainOptions::Check() const {
  net.Check();
  if (epochs < 1) throw InputError(fmt::format("--epochs must be >= 1, got {}", epochs));
  if (iterations_per_epoch < 1)
    throw InputError(fmt::format("--iterations must be >= 1, got {}", iterations_per_epoch));
  if (batch < 1) throw InputError(fmt::format("--batch must be >= 1, got {}", batch));
  if (crop < 16 || crop % net.Multiple() != 0)
    throw InputError(
        fmt::format("--crop must be >= 16 and a multiple of {}, got {}", net.Multiple(), crop));
  if (!(learning_rate > 0 && learning_rate < 1))
    throw InputError(fmt::format("--learning-rate must be in (0, 1), got {}", learning_rate));
  if (threads < 0) throw InputError("--threads must be >= 0");
  if (eval_images < 0) throw InputError("--eval-images must be >= 0");
  if (!(max_memory_mb >= 0)) throw InputError("--max-memory-mb must be >= 0");
  if (!(lovasz_weight >= 0 && lovasz_weight <= 100))
    throw InputError(fmt::format("--lovasz must be in [0, 100], got {}", lovasz_weight));
  if (!(pixel_um >= 0 && pixel_um < 1000))
    throw InputError(fmt::format("--pixel-um must be in [0, 1000), got {}", pixel_um));
  if (!(scale_jitter >= 0 && scale_jitter <= 1))
    throw InputError(fmt::format("--scale-jitter must be in [0, 1], got {}", scale_jitter));
  if (!(max_working_megapixels > 0 && max_working_megapixels <= 64))
    throw InputError(fmt::format("train-seg: max_working_megapixels must be in (0, 64], got {}",
                                 max_working_megapixels));
  if (out.empty()) throw InputError("--out is required");
  if (fs::is_directory(out))
    throw InputError(
        fmt::format("--out '{}' is a folder: give the model's file name", out.string()));
  if (!init.empty() && (!fs::is_regular_file(init) || !fs::is_regular_file(Sidecar(init))))
    throw InputError(fmt::format("--init '{}': no such model with its .json", init.string()));
  // torch::save writes a zip archive: anything else is refused before the data is read.
  if (!init.empty() && io::ReadFile(init).substr(0, 4) != std::string("PK\x03\x04", 4))
    throw InputError(fmt::format(
        "--init '{}': not a model written by train-seg (no PyTorch archive)", init.string()));
}

void SegmentationScores::Add(const cv::Mat& truth, const cv::Mat& predicted) {
  if (truth.size() != predicted.size() || truth.type() != CV_8UC1 || predicted.type() != CV_8UC1)
    throw InputError("segmentation scores: label images differ in size or are not 8-bit ids");
  for (int y = 0; y < truth.rows; ++y) {
    const uint8_t* t = truth.ptr<uint8_t>(y);
    const uint8_t* p = predicted.ptr<uint8_t>(y);
    for (int x = 0; x < truth.cols; ++x) {
      if (t[x] >= classes || p[x] >= classes)
        throw InputError(
            fmt::format("segmentation scores: class id {} out of range", std::max(t[x], p[x])));
      ++confusion[static_cast<size_t>(t[x]) * classes + p[x]];
    }
  }
}

double SegmentationScores::Iou(int c) const {
  int64_t tp = confusion[static_cast<size_t>(c) * classes + c], fp = 0, fn = 0;
  for (int k = 0; k < classes; ++k) {
    if (k == c) continue;
    fn += confusion[static_cast<size_t>(c) * classes + k];
    fp += confusion[static_cast<size_t>(k) * classes + c];
  }
  const int64_t u = tp + fp + fn;
  return u ? static_cast<double>(tp) / u : std::numeric_limits<double>::quiet_NaN();
}

double SegmentationScores::MeanIou() const {
  double s = 0;
  int n = 0;
  for (int c = 0; c < classes; ++c) {
    const double v = Iou(c);
    if (std::isfinite(v)) {
      s += v;
      ++n;
    }
  }
  return n ? s / n : std::numeric_limits<double>::quiet_NaN();
}

void KeepFreedMemoryForTorch() {
  static const bool once = [] {
    mallopt(M_MMAP_THRESHOLD, 32 << 20);  // glibc's upper limit on 64-bit
    mallopt(M_TRIM_THRESHOLD, 1 << 30);
    return true;
  }();
  (void)once;
}

cv::Mat ArgmaxWithBias(const std::vector<cv::Mat>& logits, const std::vector<double>& bias) {
  if (logits.empty()) throw InputError("no logits");
  const auto classes = static_cast<int>(logits.size());
  std::vector<float> b(classes, 0.0f);
  for (int k = 0; k < classes && k < static_cast<int>(bias.size()); ++k)
    b[k] = static_cast<float>(bias[k]);
  cv::Mat out(logits[0].size(), CV_8U);
  const auto n = static_cast<int64_t>(out.total());
  std::vector<const float*> p(classes);
  for (int k = 0; k < classes; ++k) {
    if (logits[k].size() != out.size() || logits[k].type() != CV_32F || !logits[k].isContinuous())
      throw InputError("logit planes differ in size or type");
    p[k] = logits[k].ptr<float>();
  }
  uint8_t* ids = out.ptr<uint8_t>();
  for (int64_t i = 0; i < n; ++i) {
    int best = 0;
    float v = p[0][i] + b[0];
    for (int k = 1; k < classes; ++k) {
      const float q = p[k][i] + b[k];
      if (q > v) {
        v = q;
        best = k;
      }
    }
    ids[i] = static_cast<uint8_t>(best);
  }
  return out;
}

std::vector<double> FitLogitBias(const std::vector<std::vector<cv::Mat>>& logits,
                                 const std::vector<cv::Mat>& truth, double* miou_before,
                                 double* miou_after) {
  if (logits.empty() || logits.size() != truth.size())
    throw InputError("FitLogitBias: as many logit sets as label images, at least one");
  const auto classes = static_cast<int>(logits[0].size());
  auto score = [&](const std::vector<double>& bias) {
    SegmentationScores s(classes);
    for (size_t i = 0; i < logits.size(); ++i) s.Add(truth[i], ArgmaxWithBias(logits[i], bias));
    return s.MeanIou();
  };
  std::vector<double> bias(classes, 0.0);
  double best = score(bias);
  if (miou_before != nullptr) *miou_before = best;
  // Each class in turn over the whole grid (a plateau does not stop the search), the best value
  // kept (the one nearest 0 among equals); rounds until none changes.
  for (bool changed = true; changed;) {
    changed = false;
    for (int k = 1; k < classes; ++k) {
      std::vector<double> trial = bias;
      for (int g = -16; g <= 8; ++g) {
        trial[k] = 0.25 * g;
        if (trial[k] == bias[k]) continue;
        const double m = score(trial);
        const bool better = m > best + 1e-9;
        const bool tie_nearer =
            std::abs(m - best) <= 1e-9 && std::abs(trial[k]) < std::abs(bias[k]);
        if (better || tie_nearer) {
          best = std::max(best, m);
          bias[k] = trial[k];
          changed = true;
        }
      }
    }
  }
  if (miou_after != nullptr) *miou_after = best;
  return bias;
}

double LovaszSoftmaxLoss(const std::vector<cv::Mat>& probs, const cv::Mat& labels) {
  if (probs.empty() || labels.type() != CV_8UC1)
    throw InputError("LovaszSoftmaxLoss: probability planes and an 8-bit label image");
  std::vector<cv::Mat> planes;
  for (const cv::Mat& p : probs) {
    if (p.size() != labels.size() || p.type() != CV_32F)
      throw InputError("LovaszSoftmaxLoss: planes differ from the labels in size or type");
    planes.push_back(p.isContinuous() ? p : p.clone());
  }
  return detail::Torch().Lovasz(planes, labels);
}

struct Segmenter::Impl {
  UNetConfig config;
  std::unique_ptr<detail::TorchNet> net;
};

Segmenter::Segmenter(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Segmenter::~Segmenter() = default;
Segmenter::Segmenter(Segmenter&&) noexcept = default;
Segmenter& Segmenter::operator=(Segmenter&&) noexcept = default;
const UNetConfig& Segmenter::config() const { return impl_->config; }
void Segmenter::set_mirror_classes(const std::vector<int>& mirror_classes) {
  UNetConfig c = impl_->config;
  c.mirror_classes = mirror_classes;
  c.Check();
  impl_->config = c;
}

Segmenter Segmenter::Load(const fs::path& model, int threads) {
  if (!fs::is_regular_file(model))
    throw InputError(fmt::format("segmenter model '{}' does not exist", model.string()));
  const fs::path side = Sidecar(model);
  if (!fs::is_regular_file(side))
    throw InputError(fmt::format("segmenter model '{}' has no {} beside it (its architecture)",
                                 model.string(), side.filename().string()));
  auto impl = std::make_unique<Impl>();
  impl->config = ConfigFromJson(io::ReadJson(side), side.string());
  impl->net = detail::Torch().Load(model, impl->config, threads);
  return Segmenter(std::move(impl));
}

cv::Mat Segmenter::Segment(const cv::Mat& bgr) const {
  return ArgmaxWithBias(Logits(bgr), impl_->config.logit_bias);
}

std::vector<cv::Mat> Segmenter::Logits(const cv::Mat& bgr) const {
  if (bgr.empty() || bgr.type() != CV_8UC3)
    throw InputError("segment: the image must be 8-bit with 3 channels");
  return impl_->net->Logits(bgr, impl_->config);
}

void TrainSegmenter(const SegmenterTrainOptions& o,
                    const std::function<void(const std::vector<SegmenterEpoch>&)>& on_epoch,
                    const std::function<void(const std::string&)>& log) {
  o.Check();
  {
    // The split is held in memory (RGB and labels) beside the batch's activations and their
    // gradients: measured 2.96 GB peak for 1020 images of 960x540, batch 8 of 256 px.
    const std::vector<fs::path> files = SplitImages(o.data_dir, "train", -1);
    if (!files.empty()) {
      const cv::Mat first = io::ReadImage(files[0], cv::IMREAD_COLOR);
      constexpr double kBaseMb = 500, kBytesPerImagePixel = 4, kBytesPerCropPixel = 1500;
      const double n = static_cast<double>(files.size() + o.eval_images);
      // Resampled to --pixel-um, an image grows to at most the working pixel budget.
      const double pixels = o.pixel_um > 0 ? std::max(static_cast<double>(first.total()),
                                                      o.max_working_megapixels * 1e6)
                                           : static_cast<double>(first.total());
      const double need =
          kBaseMb + (n * pixels * kBytesPerImagePixel +
                     o.batch * static_cast<double>(o.crop) * o.crop * kBytesPerCropPixel) /
                        1e6;
      const double limit = io::MemoryLimitMb(o.max_memory_mb);
      if (need > limit)
        throw InputError(fmt::format(
            "train-seg: about {:.0f} MB needed ({} images of {}x{} held in memory, batches of {} "
            "crops of {} px), above the limit of {:.0f} MB (--max-memory-mb{}); use fewer or "
            "smaller images, or raise the limit",
            need, files.size(), first.cols, first.rows, o.batch, o.crop, limit,
            o.max_memory_mb > 0 ? "" : ": 80% of this machine's memory"));
    }
  }
  detail::Torch().Train(o, on_epoch, log);
}

}  // namespace twin::pipeline
