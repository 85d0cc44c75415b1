// What the stereo pipeline takes from a bag, real or rendered: pairs of images matched by stamp,
// and the pinhole calibration their sensor_msgs/CameraInfo describe.
#pragma once

#include <filesystem>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/bag/bag.hpp"
#include "pipeline/bag/messages.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"

namespace twin::bag {

struct StereoPair {
  uint64_t stamp_ns = 0;  // the left image's header stamp
  cv::Mat left, right;    // CV_8UC3 BGR (rgb8, bgr8) or CV_8U (mono8), as the images came
};

struct StereoBag {
  std::vector<StereoPair> pairs;                  // in the left images' stamp order
  std::vector<CameraInfo> left_info, right_info;  // those of the camera_info topics, if any
  std::string left_info_topic, right_info_topic;  // "" where the bag has none
};

// An image message as OpenCV's: rgb8 and bgr8 as CV_8UC3 BGR, mono8 as CV_8U (rows copied by
// its step). InputError starting with `what` for another encoding or data shorter than stated.
cv::Mat ImageMat(const Image& image, const std::string& what);

// The camera_info topic beside an image topic, as ROS names them: the image's last name replaced
// ("/stereo/left/image_raw" -> "/stereo/left/camera_info").
std::string CameraInfoTopic(const std::string& image_topic);

// Reads the two image topics of `bag` and pairs each left image with the right image nearest in
// header stamp, within `tolerance_ns`. InputError, in one line naming the bag, when a topic is
// missing (the bag's image topics are listed), carries no images, a left image has no right one
// within the tolerance (its stamp and the nearest gap are named), the images are of an encoding
// other than rgb8, bgr8 and mono8, or differ in size.
StereoBag ReadStereoBag(const std::filesystem::path& bag, const std::string& left_topic,
                        const std::string& right_topic, uint64_t tolerance_ns);

// The same on a bag already read (`contents` must hold the two topics' messages and, for
// left_info and right_info, those of their camera_info topics); `bag` names it in messages.
StereoBag StereoPairsOf(const BagContents& contents, const std::filesystem::path& bag,
                        const std::string& left_topic, const std::string& right_topic,
                        uint64_t tolerance_ns);

// The pinhole calibration that two calibrated cameras' CameraInfo describe (plumb_bob; R and P
// of a rectified pair, P's fourth column in metres as ROS has it): K, D, the rectification R1,
// R2, P1, P2 (mm), Q, and right_from_left R, T (mm) from them. InputError naming `what` when a
// message is not of a rectified horizontal pair or the two disagree in size.
pipeline::PinholeStereo PinholeFromCameraInfo(const CameraInfo& left, const CameraInfo& right,
                                              const std::string& what);

}  // namespace twin::bag
