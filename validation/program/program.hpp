// The command-line program's frame over CLI11, the same for every command: how a command is
// declared (numeric ranges, flags over a preset), listed (--options-json) and run (a bad input
// ends in one line and exit 2, and the folders a failed run made are removed again).
// validation/cli declares the commands with it.
#pragma once

#include <CLI/CLI.hpp>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "validation/log.hpp"

namespace twin::validation::program {

// A subcommand and what runs when it is the one chosen.
struct Command {
  CLI::App* app;
  std::function<void()> run;
};
using Commands = std::vector<Command>;

// Where progress (stderr) and results (stdout) go.
struct Sinks {
  Log log, print;
};

// A numeric option's valid values, inclusive: shown in --help ("in [min, max]") and checked at
// parse time, a value outside refused in one line naming the option, the value and the range.
// NaN and infinities are refused too (CLI::Range lets NaN through). Every numeric option has one
// (tests/enumerate_cli.py fails on one that does not).
CLI::Validator InRange(double min, double max);
inline constexpr double kMaxSeed = 4294967295.0;  // seeds: 32 bits

// `cmd->add_option(name, *value, help)` with InRange(min, max): a numeric option, declared with
// its range in one call.
template <typename T>
CLI::Option* AddNumber(CLI::App* cmd, const std::string& name, T* value, double min, double max,
                       const std::string& help) {
  return cmd->add_option(name, *value, help)->check(InRange(min, max));
}

// Flags over a preset: every flag writes into `given`; Apply copies onto options built from a
// preset only the flags the user gave, in the order they were declared. Each flag is declared
// once. Keep it where it was made (the copies point back at `given`): hold it in a shared_ptr.
template <typename Options>
struct OverPreset {
  Options given;
  std::vector<std::pair<CLI::Option*, std::function<void(Options&)>>> effects;
  OverPreset() = default;
  OverPreset(const OverPreset&) = delete;
  OverPreset& operator=(const OverPreset&) = delete;

  // A numeric flag bound to one field of the options (`&Options::field`), or to a field of one
  // of its parts (`&Options::part, &Part::field`).
  template <typename T>
  CLI::Option* Add(CLI::App* cmd, const std::string& name, T Options::*field, double min,
                   double max, const std::string& help) {
    CLI::Option* opt = AddNumber(cmd, name, &(given.*field), min, max, help);
    effects.emplace_back(opt, [this, field](Options& o) { o.*field = given.*field; });
    return opt;
  }
  template <typename Part, typename T>
  CLI::Option* Add(CLI::App* cmd, const std::string& name, Part Options::*part, T Part::*field,
                   double min, double max, const std::string& help) {
    CLI::Option* opt = AddNumber(cmd, name, &(given.*part.*field), min, max, help);
    effects.emplace_back(
        opt, [this, part, field](Options& o) { (o.*part).*field = (given.*part).*field; });
    return opt;
  }
  // A flag whose effect is not a copy of one field.
  CLI::Option* Effect(CLI::Option* opt, std::function<void(Options&)> f) {
    effects.emplace_back(opt, std::move(f));
    return opt;
  }
  void Apply(Options* o) const {
    for (const auto& [opt, f] : effects) {
      if (opt->count() > 0) f(*o);
    }
  }
};

// The program: `mscs-twin --options-json` prints every option of every command as JSON (for
// tests/enumerate_cli.py); otherwise parses argv and runs the chosen command. Returns the exit
// code: 0 done, 2 a bad command line or input (one line on stderr, "mscs-twin: error: ..."),
// 1 an internal error. Before the command runs, a file output (--json, --junit, --markdown,
// --overlay) that names a folder is refused and its missing folders are made; after a failure,
// the folders the run made that are still empty are removed (an experiment's new --out folder
// with all it holds), so that a refused run leaves nothing behind.
int Run(CLI::App& app, const Commands& commands, int argc, char** argv);

}  // namespace twin::validation::program
