// The cranial-feature segmenter: a U-Net with a VGG-style encoder (the paper's "VGG U-Net") in
// libtorch on the CPU, 7 classes (assets/labels.json). libtorch stays inside segmenter.cpp.
// Images: 8-bit BGR (OpenCV order) of any size; labels: CV_8U class ids of the same size.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace twin::pipeline {

// The network's shape; saved beside the weights (`<model>.json`) so that a loader builds the same
// network (torch::save of a C++ module stores parameters only).
struct UNetConfig {
  int classes = 7;
  int base_channels = 8;      // of the first level; each level below doubles it
  int levels = 4;             // pooling steps; the input is padded to a multiple of 2^levels
  int max_channels = 0;       // cap on a level's channels (0: none): deep levels cost less
  int first_level_convs = 2;  // at the top level, where most of the time goes (1 or 2)
  // A strided stem, the U-Net at half resolution, one block at full resolution on its upsampled
  // features and the image: about a third of the time.
  bool half_resolution = false;
  // Added to each class's logit before the argmax (empty: none). The class-balanced loss makes
  // thin classes win too often (sutures: recall 0.9-0.99 at precision 0.5-0.6); a negative bias,
  // fitted on images outside the test split (FitLogitBias, `tune-seg`), trades that back.
  std::vector<double> logit_bias;
  // Test-time mirror averaging (empty: off): the logits are the mean of the image's and of its
  // left-right mirror image's (mirrored back), class k of the first taken with class
  // mirror_classes[k] of the mirror (the left and right parietals swap). Twice the time.
  std::vector<int> mirror_classes;
  void Check() const;          // throws InputError naming the field
  int Width(int level) const;  // channels of a level
  int Convs(int level) const { return level == 0 ? first_level_convs : 2; }
  int Multiple() const { return 1 << (levels + (half_resolution ? 1 : 0)); }  // input sizes
};

// libtorch's CPU allocator has no cache: every activation is a fresh malloc, and glibc serves the
// large ones (16-23 MB at 960x540) with mmap and unmaps them at free, so each pass page-faults its
// whole working set again (measured: 190-380 ms per frame instead of 61 ms). This keeps freed
// blocks in the heap (glibc's M_MMAP_THRESHOLD 32 MB, M_TRIM_THRESHOLD 1 GB): a process-wide
// allocator setting, so the program calls it (mscs-twin's main does), not the library.
void KeepFreedMemoryForTorch();

class Segmenter {
 public:
  // Reads `model` (weights) and `model`.json (UNetConfig); throws InputError naming the file.
  static Segmenter Load(const std::filesystem::path& model, int threads = 0);
  ~Segmenter();
  Segmenter(Segmenter&&) noexcept;
  Segmenter& operator=(Segmenter&&) noexcept;

  // Class ids per pixel. Throws InputError when the image is not 8-bit with 3 channels.
  cv::Mat Segment(const cv::Mat& bgr) const;
  // The raw logits (before the bias), one CV_32F plane per class, the image's size.
  std::vector<cv::Mat> Logits(const cv::Mat& bgr) const;
  const UNetConfig& config() const;
  // Turns test-time mirror averaging on (a permutation of the classes) or off (empty); throws
  // InputError if it is not a permutation.
  void set_mirror_classes(const std::vector<int>& mirror_classes);

 private:
  struct Impl;
  explicit Segmenter(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// Class ids from logits planes plus a bias per class (argmax; the first of equal maxima).
cv::Mat ArgmaxWithBias(const std::vector<cv::Mat>& logits, const std::vector<double>& bias);

// The per-class logit bias that maximises the mean IoU over `truth`: each class in turn over the
// grid [-4, 2] in steps of 0.25 (background fixed at 0; among equal scores the value nearest 0),
// in rounds until none changes. Throws InputError when
// the inputs are empty or their sizes differ.
std::vector<double> FitLogitBias(const std::vector<std::vector<cv::Mat>>& logits,
                                 const std::vector<cv::Mat>& truth, double* miou_before,
                                 double* miou_after);

// The images of a dataset folder's split (images_prepped_<split>/*.png|jpg, sorted by name, at
// most `limit` when >= 0); throws InputError naming the folder when it is missing.
std::vector<std::filesystem::path> SplitImages(const std::filesystem::path& data,
                                               const std::string& split, int limit = -1);

// The factor an image of `size` at `pixel_um` (µm a pixel at the skull) is resampled by to reach
// `working_pixel_um`: finer images shrink, coarser ones are enlarged, but no larger than
// `max_megapixels`. ResampleToWorkingScale applies it (area for shrinking, linear for enlarging;
// nearest for label images); `locate` segments at this scale and `train-seg --pixel-um` trains
// at it.
double WorkingScale(cv::Size size, double pixel_um, double working_pixel_um, double max_megapixels);
cv::Mat ResampleToWorkingScale(const cv::Mat& image, double k, bool labels);

// Per-class intersection over union from a confusion matrix of (truth, prediction) counts.
struct SegmentationScores {
  std::vector<int64_t> confusion;  // classes x classes, row = truth
  int classes = 0;
  explicit SegmentationScores(int n = 7) : confusion(static_cast<size_t>(n) * n, 0), classes(n) {}
  // Adds an image pair; throws InputError if sizes differ or a class id is out of range.
  void Add(const cv::Mat& truth, const cv::Mat& predicted);
  double Iou(int c) const;  // NaN when the class is in neither
  double MeanIou() const;   // over the classes with a defined IoU
};

// The Lovász-softmax loss that `train-seg --lovasz` adds: mean over the classes present in
// `labels` of the Lovász extension of the Jaccard loss at the errors |[label = c] - p_c|; for 0/1
// probabilities exactly the mean of 1 - IoU_c. probs: one CV_32F plane per class, labels CV_8U.
double LovaszSoftmaxLoss(const std::vector<cv::Mat>& probs, const cv::Mat& labels);

struct SegmenterTrainOptions {
  std::filesystem::path data_dir;  // keras layout (images_prepped_train/, annotations_..., test)
  std::filesystem::path out;       // the model file; checkpoints and the sidecar beside it
  UNetConfig net;
  int epochs = 20;
  int iterations_per_epoch = 250;
  int batch = 8;
  int crop = 256;               // training crops, pixels (a multiple of 2^levels)
  double learning_rate = 2e-3;  // Adam; cosine decay to 5% over the epochs
  uint64_t seed = 1;            // crops, flips and colour jitter; the initial weights
  int threads = 0;              // 0: all cores
  bool resume = false;          // continue from the checkpoint beside `out`
  std::filesystem::path init;   // start from this model's weights (same shape): fine-tuning
  int eval_images = 40;         // test-split images scored after each epoch (0: none)
  double lovasz_weight = 0;     // weight of a Lovász-softmax term added to the cross-entropy
  // > 0: every image is resampled to this scale first (µm a pixel, from the dataset's meta; the
  // scale `locate` segments at), and each crop is drawn at a random scale within
  // 1 / (1 + scale_jitter) .. 1 + scale_jitter of it. 0: images as they are.
  double pixel_um = 0;
  double max_working_megapixels = 3.0;  // as LocateOptions'
  double scale_jitter = 0.15;
  // Training is refused up front when its estimated peak memory (the images are held in memory)
  // exceeds this, MB; 0: 80% of this machine's physical memory.
  double max_memory_mb = 0;
  void Check() const;
};

struct SegmenterEpoch {
  int epoch = 0;
  double loss = 0, seconds = 0;
  std::vector<double> iou;  // per class on the eval images (NaN: class absent)
  double miou = 0;
};

// Trains and writes `out` (+ .json); after every epoch a checkpoint (`out`.checkpoint/: weights,
// optimiser state, epochs so far), each file atomic, and a call of `on_epoch` with every epoch so
// far (a resumed run's included). Progress lines go to `log`.
void TrainSegmenter(const SegmenterTrainOptions& o,
                    const std::function<void(const std::vector<SegmenterEpoch>&)>& on_epoch,
                    const std::function<void(const std::string&)>& log);

}  // namespace twin::pipeline
