// The libtorch half of the segmenter (segmenter.hpp): the network, its inference and its
// training. Built as its own shared module, libtwin_segmenter_torch.so, that segmenter.cpp loads
// at the first use (torch_module.hpp says why). The only file of the project that includes
// libtorch.
#include "pipeline/segmentation/torch_module.hpp"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>
#include <thread>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"

namespace twin::pipeline::detail {
namespace fs = std::filesystem;
namespace {

// One or two 3x3 convolutions with batch norm and ReLU: a VGG block.
struct BlockImpl : torch::nn::Module {
  BlockImpl(int in, int out, int convs)
      : c1(torch::nn::Conv2dOptions(in, out, 3).padding(1).bias(false)), b1(out) {
    register_module("c1", c1);
    register_module("b1", b1);
    if (convs > 1) {
      c2 = register_module(
          "c2", torch::nn::Conv2d(torch::nn::Conv2dOptions(out, out, 3).padding(1).bias(false)));
      b2 = register_module("b2", torch::nn::BatchNorm2d(out));
    }
  }
  torch::Tensor forward(torch::Tensor x) {
    x = torch::relu(b1(c1(x)));
    return c2 ? torch::relu(b2(c2(x))) : x;
  }
  torch::nn::Conv2d c1;
  torch::nn::BatchNorm2d b1;
  torch::nn::Conv2d c2{nullptr};
  torch::nn::BatchNorm2d b2{nullptr};
};
TORCH_MODULE(Block);

struct UNetImpl : torch::nn::Module {
  explicit UNetImpl(const UNetConfig& c)
      : half(c.half_resolution), head(torch::nn::Conv2dOptions(c.Width(0), c.classes, 1)) {
    int in = 3;
    if (half) {
      // A strided stem sees every pixel; the U-Net runs at half resolution, and a last block at
      // full resolution on its upsampled features and the image puts thin sutures back in place.
      stem = register_module(
          "stem", torch::nn::Conv2d(
                      torch::nn::Conv2dOptions(3, c.Width(0), 3).stride(2).padding(1).bias(false)));
      stem_bn = register_module("stem_bn", torch::nn::BatchNorm2d(c.Width(0)));
      in = c.Width(0);
      full = register_module("full", Block(c.Width(0) + 3, c.Width(0), 1));
    }
    for (int l = 0; l <= c.levels; ++l) {
      down.push_back(register_module(fmt::format("down{}", l), Block(in, c.Width(l), c.Convs(l))));
      in = c.Width(l);
    }
    // Up: level l+1 upsampled and concatenated with level l.
    for (int l = c.levels - 1; l >= 0; --l) {
      up.push_back(register_module(fmt::format("up{}", l),
                                   Block(c.Width(l + 1) + c.Width(l), c.Width(l), c.Convs(l))));
    }
    register_module("head", head);
  }
  static torch::Tensor Resize(const torch::Tensor& x, const torch::Tensor& like) {
    return torch::nn::functional::interpolate(
        x, torch::nn::functional::InterpolateFuncOptions()
               .size(std::vector<int64_t>{like.size(2), like.size(3)})
               .mode(torch::kBilinear)
               .align_corners(false));
  }
  torch::Tensor forward(torch::Tensor image) {
    torch::Tensor x = half ? torch::relu(stem_bn(stem(image))) : image;
    std::vector<torch::Tensor> skips;
    for (size_t l = 0; l < down.size(); ++l) {
      if (l > 0) x = torch::max_pool2d(x, 2);
      x = down[l]->forward(x);
      skips.push_back(x);
    }
    for (size_t i = 0; i < up.size(); ++i) {
      const torch::Tensor& skip = skips[skips.size() - 2 - i];
      x = up[i]->forward(torch::cat({Resize(x, skip), skip}, 1));
    }
    if (half) x = full->forward(torch::cat({Resize(x, image), image}, 1));
    return head(x);
  }
  bool half;
  torch::nn::Conv2d stem{nullptr};
  torch::nn::BatchNorm2d stem_bn{nullptr};
  Block full{nullptr};
  std::vector<Block> down, up;
  torch::nn::Conv2d head;
};
TORCH_MODULE(UNet);

void SetThreads(int threads) {
  at::init_num_threads();
  torch::set_num_threads(threads > 0 ? threads
                                     : static_cast<int>(std::thread::hardware_concurrency()));
}

// BGR 8-bit image to a 1x3xHxW float tensor in RGB, centred.
torch::Tensor ToTensor(const cv::Mat& bgr) {
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  rgb.convertTo(rgb, CV_32FC3, 1.0 / 255, -0.5);
  return torch::from_blob(rgb.data, {1, rgb.rows, rgb.cols, 3}, torch::kFloat32)
      .permute({0, 3, 1, 2})
      .contiguous();
}

// The logits of a BGR image, one plane per class: padded to the network's multiple, cropped back.
std::vector<cv::Mat> LogitPlanes(UNet& net, const UNetConfig& c, const cv::Mat& bgr) {
  const int m = c.Multiple();
  cv::Mat padded;
  cv::copyMakeBorder(bgr, padded, 0, (m - bgr.rows % m) % m, 0, (m - bgr.cols % m) % m,
                     cv::BORDER_REFLECT_101);
  torch::NoGradGuard no_grad;
  const torch::Tensor x = ToTensor(padded);
  torch::Tensor logits;
  if (c.mirror_classes.empty()) {
    logits = net->forward(x).contiguous();
  } else {
    // One pass over the image and its mirror image (a batch of two).
    const torch::Tensor both = net->forward(torch::cat({x, x.flip({3})}, 0));
    const torch::Tensor mirrored = both[1].flip({2}).index_select(
        0, torch::tensor(std::vector<int64_t>(c.mirror_classes.begin(), c.mirror_classes.end())));
    logits = ((both[0] + mirrored) * 0.5).unsqueeze(0).contiguous();
  }
  const auto classes = static_cast<int>(logits.size(1));
  std::vector<cv::Mat> planes;
  for (int k = 0; k < classes; ++k) {
    const cv::Mat plane(padded.rows, padded.cols, CV_32F,
                        logits.data_ptr<float>() + static_cast<int64_t>(k) * padded.total());
    planes.push_back(plane(cv::Rect(0, 0, bgr.cols, bgr.rows)).clone());
  }
  return planes;
}

// Class ids of a BGR image with the model's logit bias. The argmax is by hand: this build's
// argmax over the class dimension (strided) took 108 ms of 170 per frame.
cv::Mat Predict(UNet& net, const UNetConfig& c, const cv::Mat& bgr) {
  return ArgmaxWithBias(LogitPlanes(net, c, bgr), c.logit_bias);
}

// Lovász-softmax (Berman, Rannen Triki and Blaschko, CVPR 2018): for each class present in the
// batch, the Lovász extension of its Jaccard loss at the pixels' errors |[y = c] - p_c|, averaged
// over those classes. At hard (0/1) probabilities it is exactly the mean of 1 - IoU_c, so it
// trains what the mean IoU scores, where a weighted cross-entropy over-predicts thin classes.
// probs: B x C x H x W softmax outputs; labels: B x H x W class ids.
// Only errors above kLovaszTail are sorted: they come first in the order, so the weights of the
// sorted ones are exact, and the rest, weighing at most 1 in all, would add under kLovaszTail.
// A trained network's pixels are mostly far below it (the sort was 55% of a batch's time).
constexpr double kLovaszTail = 1e-3;
torch::Tensor LovaszSoftmax(const torch::Tensor& probs, const torch::Tensor& labels) {
  const int64_t classes = probs.size(1);
  const torch::Tensor p = probs.transpose(0, 1).reshape({classes, -1});
  const torch::Tensor y = labels.reshape({-1});
  std::vector<torch::Tensor> per_class;
  for (int64_t c = 0; c < classes; ++c) {
    const torch::Tensor fg_all = (y == c).to(torch::kFloat32);
    const double count = fg_all.sum().item<double>();
    if (count == 0) continue;
    const torch::Tensor err_all = (fg_all - p[c]).abs();
    const torch::Tensor kept = (err_all > kLovaszTail).nonzero().reshape({-1});
    if (kept.numel() == 0) {
      per_class.push_back(err_all.sum() * 0);  // present and right everywhere: 0, in the mean
      continue;
    }
    const auto [sorted, order] = torch::sort(err_all.index_select(0, kept), 0, true);
    const torch::Tensor fg_sorted = fg_all.index_select(0, kept).index_select(0, order);
    // The Jaccard loss of the first k errors, k = 1..n; its increments weigh the sorted errors.
    const torch::Tensor jaccard =
        1 - (count - fg_sorted.cumsum(0)) / (count + (1 - fg_sorted).cumsum(0));
    const torch::Tensor grad =
        torch::cat({jaccard.slice(0, 0, 1), jaccard.slice(0, 1) - jaccard.slice(0, 0, -1)});
    per_class.push_back(torch::dot(sorted, grad));
  }
  return per_class.empty() ? probs.sum() * 0 : torch::stack(per_class).mean();
}

std::string SaveToString(const std::function<void(std::ostream&)>& save) {
  std::ostringstream s;
  save(s);
  return s.str();
}

struct Sample {
  cv::Mat image, labels;
  std::vector<cv::Point> labelled;  // pixels with a class other than 0, subsampled
};

// The scale of every image of a split (µm a pixel at the skull), by file name, from meta/.
std::map<std::string, double> PixelSizes(const fs::path& data, const std::string& split) {
  const fs::path meta = data / "meta";
  if (!fs::is_directory(meta))
    throw InputError(
        fmt::format("{}: no meta/ (--pixel-um reads each image's scale there)", data.string()));
  std::map<std::string, double> out;
  for (const fs::directory_entry& e : fs::directory_iterator(meta)) {
    if (e.path().extension() != ".json" || e.path().filename().string()[0] == '.') continue;
    const nlohmann::json j = io::ReadJson(e.path());
    if (j.value("split", "") != split || !j.contains("views")) continue;
    for (const nlohmann::json& v : j.at("views")) {
      if (v.contains("image") && v.contains("pixel_um") && v["pixel_um"].is_number())
        out[v["image"].get<std::string>()] = v["pixel_um"].get<double>();
    }
  }
  return out;
}

// The resampling factor of each image for `o.pixel_um` (all 1 when it is 0).
std::vector<double> WorkingScales(const SegmenterTrainOptions& o, const std::string& split,
                                  const std::vector<fs::path>& files,
                                  const std::vector<cv::Size>& sizes) {
  std::vector<double> k(files.size(), 1.0);
  if (o.pixel_um <= 0) return k;
  const std::map<std::string, double> um = PixelSizes(o.data_dir, split);
  for (size_t i = 0; i < files.size(); ++i) {
    const auto it = um.find(files[i].filename().string());
    if (it == um.end() || !(it->second > 0))
      throw InputError(fmt::format("{}: no pixel_um in {} (--pixel-um needs every image's scale)",
                                   files[i].string(), (o.data_dir / "meta").string()));
    k[i] = WorkingScale(sizes[i], it->second, o.pixel_um, o.max_working_megapixels);
  }
  return k;
}

std::vector<Sample> ReadSplit(const SegmenterTrainOptions& o, const std::string& split, int limit) {
  const fs::path& data = o.data_dir;
  const fs::path labels = data / ("annotations_prepped_" + split);
  const std::vector<fs::path> files = SplitImages(data, split, limit);
  if (!fs::is_directory(labels))
    throw InputError(fmt::format("{}: no {} (a folder written by `mscs-twin dataset`?)",
                                 data.string(), labels.filename().string()));
  std::vector<Sample> out;
  for (const fs::path& f : files) {
    Sample s;
    s.image = io::ReadImage(f, cv::IMREAD_COLOR);
    const fs::path l = labels / (f.stem().string() + ".png");
    if (!fs::exists(l))
      throw InputError(fmt::format("{}: missing (the labels of {})", l.string(), f.string()));
    s.labels = io::ReadImage(l);
    if (s.labels.type() != CV_8UC1)
      throw InputError(l.string() + ": missing or not an 8-bit class-id image");
    if (s.labels.size() != s.image.size())
      throw InputError(fmt::format("{}: {}x{} but its image is {}x{}", l.string(), s.labels.cols,
                                   s.labels.rows, s.image.cols, s.image.rows));
    out.push_back(std::move(s));
  }
  std::vector<cv::Size> sizes;
  for (const Sample& s : out) sizes.push_back(s.image.size());
  const std::vector<double> k = WorkingScales(o, split, files, sizes);
  for (size_t i = 0; i < out.size(); ++i) {
    Sample& s = out[i];
    s.image = ResampleToWorkingScale(s.image, k[i], false);
    s.labels = ResampleToWorkingScale(s.labels, k[i], true);
    // Images smaller than a crop (fine ones shrunk) are padded with background.
    const int pad_x = std::max(0, o.crop - s.image.cols),
              pad_y = std::max(0, o.crop - s.image.rows);
    if (o.pixel_um > 0 && (pad_x > 0 || pad_y > 0)) {
      cv::copyMakeBorder(s.image, s.image, pad_y / 2, pad_y - pad_y / 2, pad_x / 2,
                         pad_x - pad_x / 2, cv::BORDER_CONSTANT, cv::Scalar::all(0));
      cv::copyMakeBorder(s.labels, s.labels, pad_y / 2, pad_y - pad_y / 2, pad_x / 2,
                         pad_x - pad_x / 2, cv::BORDER_CONSTANT, cv::Scalar::all(0));
    }
    for (int y = 0; y < s.labels.rows; y += 4) {
      const uint8_t* r = s.labels.ptr<uint8_t>(y);
      for (int x = 0; x < s.labels.cols; x += 4)
        if (r[x]) s.labelled.emplace_back(x, y);
    }
  }
  return out;
}

class Net : public TorchNet {
 public:
  explicit Net(const UNetConfig& c) : net_(c) {}
  std::vector<cv::Mat> Logits(const cv::Mat& bgr, const UNetConfig& config) override {
    return LogitPlanes(net_, config, bgr);
  }
  UNet net_;
};

class Backend : public TorchBackend {
 public:
  std::unique_ptr<TorchNet> Load(const fs::path& model, const UNetConfig& config,
                                 int threads) const override {
    SetThreads(threads);
    auto net = std::make_unique<Net>(config);
    try {
      std::istringstream in(io::ReadFile(model));
      torch::load(net->net_, in);
    } catch (const c10::Error& e) {
      throw InputError(fmt::format("{}: not weights of this network ({})", model.string(),
                                   std::string(e.what_without_backtrace()).substr(0, 200)));
    }
    net->net_->eval();
    return net;
  }

  double Lovasz(const std::vector<cv::Mat>& probs, const cv::Mat& labels) const override {
    const auto classes = static_cast<int64_t>(probs.size());
    torch::Tensor p = torch::empty({1, classes, labels.rows, labels.cols});
    for (int64_t c = 0; c < classes; ++c)
      p[0][c] =
          torch::from_blob(const_cast<float*>(probs[c].ptr<float>()), {labels.rows, labels.cols});
    cv::Mat ids;
    labels.convertTo(ids, CV_32S);
    const torch::Tensor y =
        torch::from_blob(ids.data, {1, labels.rows, labels.cols}, torch::kInt32).to(torch::kLong);
    return LovaszSoftmax(p, y).item<double>();
  }

  void Train(const SegmenterTrainOptions& o,
             const std::function<void(const std::vector<SegmenterEpoch>&)>& on_epoch,
             const std::function<void(const std::string&)>& log) const override;
};

// Class weights of ENet (Paszke et al. 2016), 1 / ln(1.02 + p_c) of the class frequency p_c:
// thin sutures weigh up to 50 times the background, which still counts.
std::vector<float> ClassWeights(const SegmenterTrainOptions& o, const std::vector<Sample>& train) {
  std::vector<double> freq(o.net.classes, 0);
  double total = 0;
  for (const Sample& s : train) {
    for (int y = 0; y < s.labels.rows; y += 2) {
      const uint8_t* r = s.labels.ptr<uint8_t>(y);
      for (int x = 0; x < s.labels.cols; x += 2) {
        if (r[x] >= o.net.classes)
          throw InputError(fmt::format("{}: class id {} >= {} classes", o.data_dir.string(), r[x],
                                       o.net.classes));
        freq[r[x]] += 1;
        total += 1;
      }
    }
  }
  std::vector<float> weights(o.net.classes);
  for (int c = 0; c < o.net.classes; ++c)
    weights[c] = static_cast<float>(1 / std::log(1.02 + freq[c] / total));
  return weights;
}

// The checkpoint beside the model: weights, optimiser state, epochs so far.
fs::path CheckpointFolder(const SegmenterTrainOptions& o) { return o.out.string() + ".checkpoint"; }

// Resumes from the checkpoint (--resume: `net`, `opt` and `history` as they were after its
// epoch) or starts from --init's weights; returns the epochs already done.
int RestoreOrInit(const SegmenterTrainOptions& o, UNet& net, torch::optim::Adam& opt,
                  std::vector<SegmenterEpoch>* history,
                  const std::function<void(const std::string&)>& log) {
  const fs::path checkpoint = CheckpointFolder(o);
  if (o.resume) {
    io::RemoveStaleTemporaries(o.out.has_parent_path() ? o.out.parent_path() : ".");
    io::RemoveStaleTemporaries(checkpoint);
  }
  int first_epoch = 0;
  if (o.resume && fs::is_regular_file(checkpoint / "state.json")) {
    const nlohmann::json st = io::ReadJson(checkpoint / "state.json");
    const UNetConfig saved = ConfigFromJson(st, (checkpoint / "state.json").string());
    if (saved.base_channels != o.net.base_channels || saved.levels != o.net.levels ||
        saved.max_channels != o.net.max_channels ||
        saved.first_level_convs != o.net.first_level_convs ||
        saved.half_resolution != o.net.half_resolution)
      throw InputError(checkpoint.string() + ": a checkpoint of another network shape");
    first_epoch = st.at("epoch").get<int>();
    for (const nlohmann::json& h : st.at("history")) {
      SegmenterEpoch e;
      e.epoch = h.at("epoch").get<int>();
      e.loss = h.at("loss").get<double>();
      e.seconds = h.at("seconds").get<double>();
      e.miou = h.at("miou").is_number() ? h.at("miou").get<double>() : NAN;
      for (const nlohmann::json& v : h.at("iou"))
        e.iou.push_back(v.is_number() ? v.get<double>() : NAN);
      history->push_back(e);
    }
    std::istringstream w(io::ReadFile(checkpoint / st.value("weights", "model.pt"))),
        a(io::ReadFile(checkpoint / st.value("optimizer", "optimizer.pt")));
    torch::load(net, w);
    torch::load(opt, a);
    log(fmt::format("train-seg: resumed after epoch {}", first_epoch));
  } else if (!o.init.empty()) {
    // Fine-tuning: the weights of a model of the same shape; a fresh optimiser and schedule.
    const fs::path side = Sidecar(o.init);
    if (!fs::is_regular_file(o.init) || !fs::is_regular_file(side))
      throw InputError(fmt::format("--init '{}': no such model with its .json", o.init.string()));
    const UNetConfig c = ConfigFromJson(io::ReadJson(side), side.string());
    if (c.base_channels != o.net.base_channels || c.levels != o.net.levels ||
        c.max_channels != o.net.max_channels || c.first_level_convs != o.net.first_level_convs ||
        c.half_resolution != o.net.half_resolution || c.classes != o.net.classes)
      throw InputError(fmt::format("--init '{}': a model of another network shape than asked for",
                                   o.init.string()));
    try {
      std::istringstream w(io::ReadFile(o.init));
      torch::load(net, w);
    } catch (const c10::Error& e) {
      throw InputError(fmt::format("--init '{}': not weights of this network ({})", o.init.string(),
                                   std::string(e.what_without_backtrace()).substr(0, 200)));
    }
    log(fmt::format("train-seg: starting from the weights of {}", o.init.string()));
  }
  return first_epoch;
}

// One batch of training crops and their labels, drawn from `rng`.
void DrawBatch(const SegmenterTrainOptions& o, const std::vector<Sample>& train,
               std::mt19937_64& rng, torch::Tensor* images_out, torch::Tensor* labels_out) {
  const int n = o.crop;
  std::uniform_real_distribution<double> u(0, 1);
  torch::Tensor images = torch::empty({o.batch, 3, n, n}),
                labels = torch::empty({o.batch, n, n}, torch::kLong);
  for (int b = 0; b < o.batch; ++b) {
    const Sample& s = train[static_cast<size_t>(u(rng) * train.size()) % train.size()];
    // Most crops around a labelled pixel, the rest anywhere.
    int cx, cy;
    if (!s.labelled.empty() && u(rng) < 0.85) {
      const cv::Point p =
          s.labelled[static_cast<size_t>(u(rng) * s.labelled.size()) % s.labelled.size()];
      cx = p.x + static_cast<int>((u(rng) - 0.5) * n * 0.8);
      cy = p.y + static_cast<int>((u(rng) - 0.5) * n * 0.8);
    } else {
      cx = static_cast<int>(u(rng) * s.image.cols);
      cy = static_cast<int>(u(rng) * s.image.rows);
    }
    // At the working scale, a crop of m pixels resized to n: the scale varies about it.
    int m = n;
    if (o.pixel_um > 0 && o.scale_jitter > 0) {
      const double j = std::log1p(o.scale_jitter);
      m = std::min({static_cast<int>(std::lround(n * std::exp((2 * u(rng) - 1) * j))), s.image.cols,
                    s.image.rows});
    }
    const int x0 = std::clamp(cx - m / 2, 0, s.image.cols - m),
              y0 = std::clamp(cy - m / 2, 0, s.image.rows - m);
    cv::Mat img = s.image(cv::Rect(x0, y0, m, m)).clone(),
            lab = s.labels(cv::Rect(x0, y0, m, m)).clone();
    if (m != n) {
      cv::resize(img, img, cv::Size(n, n), 0, 0, m > n ? cv::INTER_AREA : cv::INTER_LINEAR);
      cv::resize(lab, lab, cv::Size(n, n), 0, 0, cv::INTER_NEAREST);
    }
    if (u(rng) < 0.5) {
      // A mirror image swaps the animal's left and right parietals.
      cv::flip(img, img, 1);
      cv::flip(lab, lab, 1);
      for (int y = 0; y < n; ++y) {
        uint8_t* r = lab.ptr<uint8_t>(y);
        for (int x = 0; x < n; ++x) r[x] = r[x] == 5 ? 6 : r[x] == 6 ? 5 : r[x];
      }
    }
    // Colour jitter: gain per channel, contrast, brightness.
    cv::Mat f;
    img.convertTo(f, CV_32FC3);
    const double contrast = 0.8 + 0.4 * u(rng), bright = (u(rng) - 0.5) * 40;
    const cv::Scalar gain(0.9 + 0.2 * u(rng), 0.9 + 0.2 * u(rng), 0.9 + 0.2 * u(rng));
    f = f.mul(cv::Scalar::all(contrast).mul(gain)) + cv::Scalar::all(bright);
    f.convertTo(img, CV_8UC3);
    images[b] = ToTensor(img)[0];
    cv::Mat lab64;
    lab.convertTo(lab64, CV_32S);
    labels[b] = torch::from_blob(lab64.data, {n, n}, torch::kInt32).to(torch::kLong);
  }
  *images_out = images;
  *labels_out = labels;
}

// After an epoch (the last of `history`): the checkpoint, then the model so far.
void WriteCheckpoint(const SegmenterTrainOptions& o, UNet& net, torch::optim::Adam& opt,
                     const std::vector<SegmenterEpoch>& history) {
  // Checkpoint: weights and optimiser state under the epoch's names, then the state that names
  // them (each file atomic), then the older epoch's files removed: a kill at any point leaves a
  // state whose files are there and of its epoch.
  const fs::path checkpoint = CheckpointFolder(o);
  fs::create_directories(checkpoint);
  const std::string weights = fmt::format("model_e{:04d}.pt", history.back().epoch),
                    optimizer = fmt::format("optimizer_e{:04d}.pt", history.back().epoch);
  io::WriteFileAtomic(checkpoint / weights,
                      SaveToString([&](std::ostream& s) { torch::save(net, s); }));
  io::WriteFileAtomic(checkpoint / optimizer,
                      SaveToString([&](std::ostream& s) { torch::save(opt, s); }));
  nlohmann::json st = ConfigJson(o.net);
  st["epoch"] = history.back().epoch;
  st["seed"] = o.seed;
  nlohmann::json hist = nlohmann::json::array();
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  for (const SegmenterEpoch& h : history) {
    nlohmann::json iou = nlohmann::json::array();
    for (double v : h.iou) iou.push_back(num(v));
    hist.push_back({{"epoch", h.epoch},
                    {"loss", h.loss},
                    {"seconds", h.seconds},
                    {"miou", num(h.miou)},
                    {"iou", iou}});
  }
  st["history"] = hist;
  st["weights"] = weights;
  st["optimizer"] = optimizer;
  io::WriteJsonAtomic(checkpoint / "state.json", st);
  for (const fs::directory_entry& f : fs::directory_iterator(checkpoint)) {
    const std::string name = f.path().filename().string();
    if (name != weights && name != optimizer && name != "state.json") fs::remove(f.path());
  }
  // The model so far, with its sidecar: usable at any time.
  io::WriteJsonAtomic(Sidecar(o.out), ConfigJson(o.net));
  io::WriteFileAtomic(o.out, SaveToString([&](std::ostream& s) { torch::save(net, s); }));
}

void Backend::Train(const SegmenterTrainOptions& o,
                    const std::function<void(const std::vector<SegmenterEpoch>&)>& on_epoch,
                    const std::function<void(const std::string&)>& log) const {
  const std::vector<Sample> train = ReadSplit(o, "train", -1);
  if (train.empty()) throw InputError(o.data_dir.string() + ": no training images");
  const std::vector<Sample> eval =
      o.eval_images ? ReadSplit(o, "test", o.eval_images) : std::vector<Sample>{};
  for (const Sample& s : train) {
    if (s.image.cols < o.crop || s.image.rows < o.crop)
      throw InputError(fmt::format("--crop {} is larger than a training image ({}x{})", o.crop,
                                   s.image.cols, s.image.rows));
  }
  SetThreads(o.threads);
  torch::manual_seed(o.seed);
  UNet net(o.net);
  torch::optim::Adam opt(net->parameters(), torch::optim::AdamOptions(o.learning_rate));

  const std::vector<float> weights = ClassWeights(o, train);
  const torch::Tensor class_weights = torch::tensor(weights);
  log(fmt::format("train-seg: {} training images, {} eval images, class weights {:.2f}",
                  train.size(), eval.size(), fmt::join(weights, " ")));

  std::vector<SegmenterEpoch> history;
  const int first_epoch = RestoreOrInit(o, net, opt, &history, log);
  for (int epoch = first_epoch; epoch < o.epochs; ++epoch) {
    const auto t0 = std::chrono::steady_clock::now();
    // Cosine decay of the learning rate to 5%.
    const double lr =
        o.learning_rate * (0.05 + 0.95 * 0.5 * (1 + std::cos(M_PI * epoch / o.epochs)));
    for (auto& g : opt.param_groups()) static_cast<torch::optim::AdamOptions&>(g.options()).lr(lr);
    net->train();
    double loss_sum = 0;
    for (int it = 0; it < o.iterations_per_epoch; ++it) {
      // Seeded by (seed, epoch, iteration): a resumed run draws what the whole run would.
      std::mt19937_64 rng(o.seed * 1000003ull + static_cast<uint64_t>(epoch) * 100000ull + it);
      torch::Tensor images, labels;
      DrawBatch(o, train, rng, &images, &labels);
      opt.zero_grad();
      const torch::Tensor logits = net->forward(images);
      torch::Tensor loss = torch::nn::functional::cross_entropy(
          logits, labels, torch::nn::functional::CrossEntropyFuncOptions().weight(class_weights));
      if (o.lovasz_weight > 0)
        loss = loss + o.lovasz_weight * LovaszSoftmax(torch::softmax(logits, 1), labels);
      loss.backward();
      opt.step();
      loss_sum += loss.item<double>();
      if ((it + 1) % 50 == 0)
        log(fmt::format("train-seg: epoch {} iteration {}/{} loss {:.4f}", epoch + 1, it + 1,
                        o.iterations_per_epoch, loss_sum / (it + 1)));
    }
    SegmenterEpoch e;
    e.epoch = epoch + 1;
    e.loss = loss_sum / o.iterations_per_epoch;
    // Scores on the eval images, whole frames as `segment` sees them.
    net->eval();
    SegmentationScores scores(o.net.classes);
    for (const Sample& s : eval) scores.Add(s.labels, Predict(net, o.net, s.image));
    for (int c = 0; c < o.net.classes; ++c) e.iou.push_back(scores.Iou(c));
    e.miou = scores.MeanIou();
    e.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

    history.push_back(e);
    WriteCheckpoint(o, net, opt, history);
    log(fmt::format("train-seg: epoch {}/{} loss {:.4f} mIoU {:.3f} ({:.0f} s)", e.epoch, o.epochs,
                    e.loss, e.miou, e.seconds));
    on_epoch(history);
  }
  if (first_epoch >= o.epochs) {
    // Resumed after the last epoch's checkpoint: a kill may have come before its model and record.
    io::WriteJsonAtomic(Sidecar(o.out), ConfigJson(o.net));
    io::WriteFileAtomic(o.out, SaveToString([&](std::ostream& s) { torch::save(net, s); }));
    on_epoch(history);
  }
}

}  // namespace
}  // namespace twin::pipeline::detail

extern "C" uint64_t twin_segmenter_torch_abi() { return twin::pipeline::detail::kTorchModuleAbi; }

extern "C" const twin::pipeline::detail::TorchBackend* twin_segmenter_torch_backend_v1() {
  static const twin::pipeline::detail::Backend backend;
  return &backend;
}
