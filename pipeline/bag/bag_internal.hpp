// What the two formats' files share (bag.cpp, mcap.cpp, ros1_bag.cpp); not a public header.
#pragma once

#include <filesystem>

#include "pipeline/bag/bag.hpp"

namespace twin::bag {

// Renames a writer's temporary (io::TempName) to `path`; InputError naming `path` when it cannot.
void CommitBag(const std::filesystem::path& tmp, const std::filesystem::path& path);

std::unique_ptr<BagWriter> OpenMcap(const std::filesystem::path& path, const BagWriteOptions& o);
BagContents ReadMcap(const std::filesystem::path& path, const std::set<std::string>& topics);
std::unique_ptr<BagWriter> OpenRos1(const std::filesystem::path& path, const BagWriteOptions& o);
BagContents ReadRos1(const std::filesystem::path& path, const std::set<std::string>& topics);

}  // namespace twin::bag
