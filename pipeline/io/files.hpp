// Atomic file output: a reader never sees a half-written file, and an interrupted run leaves
// either the old file or the new one.
#pragma once

#include <filesystem>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <string_view>

namespace twin::io {

// Writes `bytes` to a temporary file next to `path`, flushes it, then renames it over `path`.
// Throws InputError naming `path` when the directory is not writable.
void WriteFileAtomic(const std::filesystem::path& path, std::string_view bytes);

// Pretty-printed JSON, written atomically.
void WriteJsonAtomic(const std::filesystem::path& path, const nlohmann::json& value);

// Creates `dir` and its parents if missing; throws InputError "cannot create output folder" naming
// it when that fails (a file in the way, no permission).
void CreateOutputFolder(const std::filesystem::path& dir);

// Removes the temporary files (`<name>.tmp.<pid>.<n>`) that writers killed before their rename
// left in `dir` (not its subfolders): those of processes that no longer exist. For resumed runs.
void RemoveStaleTemporaries(const std::filesystem::path& dir);

// This machine's physical memory, MB (0 when unknown): the default of the memory limits that
// render and train-seg check up front.
double PhysicalMemoryMb();

// Reads a whole file; throws InputError naming `path` if it cannot be read.
std::string ReadFile(const std::filesystem::path& path);

// Reads and parses a JSON file; throws InputError naming `path` on I/O or parse errors.
nlohmann::json ReadJson(const std::filesystem::path& path);

}  // namespace twin::io
