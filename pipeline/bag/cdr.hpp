// ROS 2's wire format for the bench's messages: CDR (OMG XCDR1, little-endian, with its 4-byte
// encapsulation header), as rmw and `ros2 bag` write it, and the messages' ros2msg definitions
// (the text an MCAP schema holds, dependencies after 80 '=' and "MSG: pkg/Type" lines).
#pragma once

#include <string>
#include <string_view>

#include "pipeline/bag/messages.hpp"

namespace twin::bag {

std::string EncodeCdr(const Message& m);

// `ros2_type` as RosType2 gives it ("sensor_msgs/msg/Image"). Throws std::runtime_error with the
// cause when `bytes` is short, has trailing garbage, an unknown encapsulation or a field out of
// range (a string without its terminator, a sequence longer than the message).
Message DecodeCdr(const std::string& ros2_type, std::string_view bytes);

// "sensor_msgs/msg/Image" for an Image; empty for a type the bench does not know.
std::string RosType2(const Message& m);
bool IsKnownRos2Type(const std::string& ros2_type);

// The ros2msg definition of `ros2_type` with its dependencies.
std::string Ros2Definition(const std::string& ros2_type);

}  // namespace twin::bag
