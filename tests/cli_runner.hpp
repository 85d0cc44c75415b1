// Runs the mscs-twin command line from the end-to-end tests (TWIN_CLI_PATH).
#pragma once

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <map>
#include <sstream>
#include <string>

#include "test_util.hpp"

namespace twin::testing {

struct Result {
  int exit_code = -1;
  std::string out, err;
};

// A path quoted for the shell (appended piecewise: GCC 12's -Wrestrict misfires on "'" + s + "'").
inline std::string Q(const std::filesystem::path& p) {
  std::string q = "'";
  q += p.string();
  q += '\'';
  return q;
}

#ifdef TWIN_SOURCE_DIR
// `render` of tests/data/scenes/mesh_object.yaml, its one mesh read from `mesh`.
inline std::string RenderMesh(const std::filesystem::path& mesh) {
  return "render " + Q(TestData("scenes/mesh_object.yaml")) + " --set " +
         Q("objects.0.path=" + mesh.string());
}
#endif

// Every file under `root`: its path relative to `root` -> its bytes (for byte-for-byte runs).
inline std::map<std::string, std::string> FilesUnder(const std::filesystem::path& root) {
  std::map<std::string, std::string> out;
  for (const auto& e : std::filesystem::recursive_directory_iterator(root))
    if (e.is_regular_file())
      out[std::filesystem::relative(e.path(), root).string()] = Slurp(e.path());
  return out;
}

// stdout and stderr go through files in `dir`; `env` ("NAME=value ...") is set for the program.
inline Result RunCli(const TempDir& dir, const std::string& args, const std::string& env = "") {
  const std::string cmd = env + " '" + TWIN_CLI_PATH + "' " + args + " >'" +
                          (dir / "stdout").string() + "' 2>'" + (dir / "stderr").string() + "'";
  const int status = std::system(cmd.c_str());
  Result r;
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  r.out = Slurp(dir / "stdout");
  r.err = Slurp(dir / "stderr");
  return r;
}

// One line, naming what was wrong, and nothing written.
inline void ExpectCleanFailure(const TempDir& dir, const std::string& args,
                               const std::string& names) {
  const Result r = RunCli(dir, args + " --out '" + (dir / "out").string() + "'");
  EXPECT_NE(r.exit_code, 0) << args;
  EXPECT_LT(r.exit_code, 128) << "crashed: " << args;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_THAT(r.err, ::testing::HasSubstr(names)) << args;
  EXPECT_FALSE(std::filesystem::exists(dir / "out")) << "partial output for " << args;
}

}  // namespace twin::testing
