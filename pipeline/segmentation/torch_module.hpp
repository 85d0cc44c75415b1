// Internal to the segmenter: the interface between segmenter.cpp and its libtorch half,
// torch_module.cpp, which is built as a shared module of its own (libtwin_segmenter_torch.so)
// and loaded at the first Segmenter::Load, TrainSegmenter or LovaszSoftmaxLoss. Linked into the
// program, libtorch's start-up (its operator registry, and binding some 100k symbols across the
// program's 360 libraries) took about 0.6 s of every command's 0.75 s start, segmenting or not.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/segmentation/segmenter.hpp"

namespace twin::pipeline::detail {

// A loaded network. Logits as Segmenter::Logits, with `config`'s mirror averaging.
class TorchNet {
 public:
  virtual ~TorchNet() = default;
  virtual std::vector<cv::Mat> Logits(const cv::Mat& bgr, const UNetConfig& config) = 0;
};

// What the module gives. Errors are twin::InputError naming the input.
class TorchBackend {
 public:
  virtual ~TorchBackend() = default;
  // The weights of `model`, of the network `config` describes; `threads` 0: all cores.
  virtual std::unique_ptr<TorchNet> Load(const std::filesystem::path& model,
                                         const UNetConfig& config, int threads) const = 0;
  // TrainSegmenter after its checks (options, memory estimate).
  virtual void Train(const SegmenterTrainOptions& o,
                     const std::function<void(const std::vector<SegmenterEpoch>&)>& on_epoch,
                     const std::function<void(const std::string&)>& log) const = 0;
  // LovaszSoftmaxLoss after its checks: planes continuous CV_32F of the labels' size.
  virtual double Lovasz(const std::vector<cv::Mat>& probs, const cv::Mat& labels) const = 0;
};

// The module's backend, loaded once (never unloaded). Looked for at $MSCS_TWIN_TORCH_MODULE,
// then beside the running program (../lib/mscs_twin/ of its folder: the build tree and an
// install), then at the install's absolute path; throws InputError listing where it looked.
const TorchBackend& Torch();

// The sidecar of a model (`model`.json) and the network shape it stores; shared by both halves.
std::filesystem::path Sidecar(const std::filesystem::path& model);
nlohmann::json ConfigJson(const UNetConfig& c);
UNetConfig ConfigFromJson(const nlohmann::json& j, const std::string& file);

}  // namespace twin::pipeline::detail

namespace twin::pipeline::detail {
// What both halves must agree on beyond TorchBackend's virtual functions: the project's version
// and the sizes of the structs that cross (a module of another build is refused, not called).
inline constexpr uint64_t kTorchModuleAbi =
    (static_cast<uint64_t>(TWIN_VERSION_NUMBER) << 32) ^ (sizeof(UNetConfig) << 20) ^
    (sizeof(SegmenterTrainOptions) << 8) ^ sizeof(SegmenterEpoch) ^ (sizeof(cv::Mat) << 24);
}  // namespace twin::pipeline::detail

// The module's exported symbols (it is built with hidden visibility): its kTorchModuleAbi, then
// the backend; the version in the name changes with TorchBackend.
extern "C" __attribute__((visibility("default"))) uint64_t twin_segmenter_torch_abi();
extern "C" __attribute__((visibility("default"))) const twin::pipeline::detail::TorchBackend*
twin_segmenter_torch_backend_v1();
