#include "validation/program/program.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <new>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::validation::program {
namespace {

// CLI11 says only "A subcommand is required" when a command group gets a name it does not know:
// name the word and the choices instead.
std::string SubcommandError(CLI::App& app, int argc, char** argv) {
  CLI::App* group = &app;
  std::string path;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg.rfind("-", 0) == 0) break;
    CLI::App* sub = nullptr;
    for (CLI::App* c : group->get_subcommands({})) {
      if (c->get_name() == arg) sub = c;
    }
    if (sub == nullptr) {
      std::string choices;
      for (const CLI::App* c : group->get_subcommands({}))
        choices += (choices.empty() ? "" : ", ") + c->get_name();
      return (path.empty() ? "" : path + ": ") + "unknown command '" + arg + "' (" + choices + ")";
    }
    path += (path.empty() ? "" : " ") + arg;
    group = sub;
  }
  std::string choices;
  for (const CLI::App* c : group->get_subcommands({}))
    choices += (choices.empty() ? "" : ", ") + c->get_name();
  return (path.empty() ? "" : path + ": ") + "a command is required (" + choices + ")";
}

// `mscs-twin --options-json`: every option of every command, read from the parser, for the test
// that tries each at its extremes (tests/enumerate_cli.py).
void AddOptions(const CLI::App& app, const std::string& path, nlohmann::json* out) {
  for (const CLI::Option* o : app.get_options()) {
    if (o->get_name() == "--help") continue;
    out->push_back({{"command", path},
                    {"name", o->get_name()},
                    {"type", o->get_type_name()},
                    {"flag", o->get_expected_max() == 0},
                    {"items", o->get_items_expected_max()},
                    {"required", o->get_required()},
                    {"positional", o->get_positional()},
                    {"default", o->get_default_str()}});
  }
  for (const CLI::App* sub : app.get_subcommands({}))
    AddOptions(*sub, path.empty() ? sub->get_name() : path + " " + sub->get_name(), out);
}

// The chosen command's outputs, before it runs: a file output (--json, --junit, --markdown,
// --overlay) that names a folder is refused, and its missing folders are made; --out (a folder or
// a file, by command) is watched. (`view --snapshot` checks its own path.) After a failure, the
// folders this run made that are still empty are removed: a refused run leaves nothing behind.
class OutputFolders {
 public:
  void Prepare(const CLI::App& cmd) {
    namespace fs = std::filesystem;
    const fs::path cwd = fs::weakly_canonical(fs::current_path());
    for (const CLI::Option* o : cmd.get_options()) {
      if (o->count() == 0) continue;
      const std::string name = o->get_name();
      const bool file =
          name == "--json" || name == "--junit" || name == "--markdown" || name == "--overlay";
      if (!file && name != "--out") continue;
      for (const std::string& v : o->results()) {
        // Normalised ("new/.." is the folder above), so that the checks below see what the
        // command will use.
        const fs::path p = fs::weakly_canonical(fs::absolute(v));
        if (file && fs::is_directory(p))
          throw InputError(fmt::format("{} '{}' is a folder: give a file name", name, v));
        // An experiment has no --resume: a folder it made holds only a failed run's first steps
        // (the registration experiment's calibration), and goes with it.
        // Only a path that is nothing yet (not even a dangling link) and is not the working
        // folder or above it.
        const bool above_cwd =
            std::mismatch(p.begin(), p.end(), cwd.begin(), cwd.end()).first == p.end();
        if (!file && !fs::exists(fs::symlink_status(p)) && !above_cwd &&
            cmd.get_parent() != nullptr && cmd.get_parent()->get_name() == "experiment")
          whole_.push_back(p);
        Watch(file ? p.parent_path() : p);
        if (file) io::CreateOutputFolder(p.parent_path());
      }
    }
  }
  void CleanUp() const {
    std::error_code ec;
    for (const std::filesystem::path& d : whole_) std::filesystem::remove_all(d, ec);
    for (const std::filesystem::path& d : dirs_) {
      if (std::filesystem::is_directory(d, ec) && std::filesystem::is_empty(d, ec))
        std::filesystem::remove(d, ec);
    }
  }

 private:
  // `p` and each missing folder above it, deepest first.
  void Watch(std::filesystem::path p) {
    std::error_code ec;
    while (!p.empty() && !std::filesystem::exists(p, ec) && p.has_parent_path() &&
           p.parent_path() != p) {
      dirs_.push_back(p);
      p = p.parent_path();
    }
  }
  std::vector<std::filesystem::path> dirs_, whole_;
};

}  // namespace

CLI::Validator InRange(double min, double max) {
  const std::string range = fmt::format("[{}, {}]", min, max);
  return CLI::Validator(
      [min, max, range](std::string& value) -> std::string {
        const char* begin = value.c_str();
        char* end = nullptr;
        const double v = std::strtod(begin, &end);
        if (end == begin || *end != '\0') return fmt::format("'{}' is not a number", value);
        if (!std::isfinite(v)) return fmt::format("{} is not a finite number in {}", value, range);
        if (v < min || v > max) return fmt::format("{} is outside {}", value, range);
        return "";
      },
      "in " + range);
}

int Run(CLI::App& app, const Commands& commands, int argc, char** argv) {
  if (argc == 2 && std::string(argv[1]) == "--options-json") {
    nlohmann::json options = nlohmann::json::array();
    AddOptions(app, "", &options);
    std::cout << options.dump(1) << "\n";
    return 0;
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    const std::string what = e.what();
    std::cerr << "mscs-twin: error: "
              << (what == "A subcommand is required" ? SubcommandError(app, argc, argv) : what)
              << "\n";
    return 2;
  }
  // Folders this run made for its outputs: removed again when it fails and leaves them empty.
  OutputFolders made;
  try {
    for (const Command& c : commands) {
      if (c.app->parsed()) {
        made.Prepare(*c.app);
        c.run();
        return 0;
      }
    }
    std::cerr << "mscs-twin: error: no command run\n";
    return 2;
  } catch (const InputError& e) {
    made.CleanUp();
    std::cerr << "mscs-twin: error: " << e.what() << "\n";
    return 2;
  } catch (const std::bad_alloc&) {
    made.CleanUp();
    // Sizes the inputs or options imply that no check caught first: still the input's doing.
    std::cerr << "mscs-twin: error: out of memory: the inputs or options ask for more memory "
                 "than this machine has (std::bad_alloc)\n";
    return 2;
  } catch (const std::length_error& e) {
    made.CleanUp();
    std::cerr << "mscs-twin: error: a size beyond what the program can hold, from the inputs or "
                 "options (std::length_error: "
              << e.what() << ")\n";
    return 2;
  } catch (const std::filesystem::filesystem_error& e) {
    // A path of the user's that the file system refused (a file where a folder must go, no
    // permission): the message names it.
    made.CleanUp();
    std::cerr << "mscs-twin: error: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    made.CleanUp();
    std::cerr << "mscs-twin: internal error: " << e.what() << "\n";
    return 1;
  }
}

}  // namespace twin::validation::program
