// Atomic file output: a reader never sees a half-written file, and an interrupted run leaves
// either the old file or the new one.
#pragma once

#include <filesystem>
#include <functional>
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

// A temporary name beside `path` (`<path>.tmp.<pid>.<n>`, unique in this process), for a writer
// that renames it over `path` when done; RemoveStaleTemporaries knows it.
std::string TempName(const std::filesystem::path& path);

// Removes the temporary files (`<name>.tmp.<pid>.<n>`) that writers killed before their rename
// left in `dir` (not its subfolders): those of processes that no longer exist. For resumed runs.
void RemoveStaleTemporaries(const std::filesystem::path& dir);

// Refuses work whose output would not fit, before it starts: `bytes` (an estimate of what it
// writes) against the space free on the disk that holds `out` (its nearest existing folder).
// Throws InputError "<what> need about <bytes> (<how>), but '<folder>' has <free> free".
void CheckFreeDisk(const std::filesystem::path& out, double bytes, const std::string& what,
                   const std::string& how);
// 1234567 -> "1.2 MB" (powers of 1000, B to EB).
std::string HumanBytes(double bytes);

// The memory limit that work is checked against up front (render, train-seg, SGBM's buffers,
// RANSAC's draws), MB: `given` when > 0, else the environment's MSCS_TWIN_MAX_MEMORY_MB when set
// (a number > 0, else InputError naming it), else 80% of this machine's physical memory (no
// limit when that is unknown).
double MemoryLimitMb(double given);

// True when no process `pid` exists: what a temporary file or folder named with its writer's pid
// needs before it is removed as a killed run's leftover.
bool WriterIsGone(long pid);

// Runs `work` in a child process (fork) and returns the bytes it returns: for third-party readers
// that crash, abort or loop on some malformed files (assimp, PCL, VTK; found by fuzzing), so that
// such a file costs one error line, not the program. `work` may throw InputError (it comes back as
// itself); any other exception, a signal, or `seconds` passing (the child is killed) becomes an
// InputError that starts with `what` (e.g. "cannot load mesh 'x.obj'"). `work` must not need
// the parent's other threads.
std::string RunIsolated(const std::function<std::string()>& work, const std::string& what,
                        double seconds);

// Whether `path` is a regular file (IsFile) or exists at all (Exists); false, not an exception,
// when the system cannot tell (a name too long, a folder without permission): for user paths.
bool IsFile(const std::filesystem::path& path);
bool Exists(const std::filesystem::path& path);

// Reads a whole file; throws InputError naming `path` if it cannot be read.
std::string ReadFile(const std::filesystem::path& path);

// Reads and parses a JSON file; throws InputError naming `path` on I/O or parse errors.
nlohmann::json ReadJson(const std::filesystem::path& path);

}  // namespace twin::io
