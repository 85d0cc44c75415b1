#include "validation/threads.hpp"

#include <tbb/global_control.h>

#include <memory>
#include <opencv2/core/utility.hpp>

namespace twin::validation {

void LimitThreads(int threads) {
  if (threads <= 0) return;
  cv::setNumThreads(threads);
  static std::unique_ptr<tbb::global_control> limit;
  limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                static_cast<size_t>(threads));
}

}  // namespace twin::validation
