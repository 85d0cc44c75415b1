// `mscs-twin register`: any two PLY point clouds, no twin involved; the work is in
// validation/registration/register_files.
#include <memory>
#include <string>
#include <vector>

#include "pipeline/io/errors.hpp"
#include "pipeline/registration/presets.hpp"
#include "pipeline/registration/register.hpp"
#include "validation/cli/cli.hpp"
#include "validation/registration/register_files.hpp"

namespace twin::validation::cli {
namespace {

void AddMethodOption(CLI::App* cmd, std::string* method) {
  cmd->add_option("--method", *method,
                  "Preset: R, R+Cs, R+Co or R+Cs+Co (the options below override it)")
      ->check(CLI::IsMember({"R", "R+Cs", "R+Co", "R+Cs+Co"}));
}

pipeline::RegistrationOptions Preset(const std::string& method) {
  return method.empty() ? pipeline::RegistrationOptions{} : pipeline::RegistrationPreset(method);
}

}  // namespace

pipeline::RegistrationOptions RegistrationOptionsFromFlags(const std::vector<std::string>& flags) {
  CLI::App app("register's options");
  std::string method;
  std::vector<double> nominal = {180, 0, 0};
  OverPreset<pipeline::RegistrationOptions> given;
  AddMethodOption(&app, &method);
  AddRegistrationOptions(&app, &given, &nominal);
  std::vector<std::string> args(flags.rbegin(), flags.rend());  // CLI11 reads them last first
  try {
    app.parse(args);
  } catch (const CLI::ParseError& e) {
    throw InputError(e.what());
  }
  pipeline::RegistrationOptions o = Preset(method);
  given.Apply(&o);
  FinishRegistrationOptions(&o, nominal);
  return o;
}

void AddRegisterCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<RegisterArgs>();
  auto method = std::make_shared<std::string>();
  // The flags write into their own copy; after parsing, the preset is built and only the flags
  // the user gave are applied over it (OverPreset).
  CLI::App* cmd = app.add_subcommand(
      "register", "Register a model cloud to a coloured cloud (RANSAC + colored ICP)");
  cmd->add_option("--cloud", a->cloud, "Target cloud (PLY), e.g. the masked Cloud B")->required();
  cmd->add_option("--model", a->model, "Source cloud (PLY), e.g. the model's Cloud A")->required();
  cmd->add_option("--json", a->json, "Also write the result here");
  AddMethodOption(cmd, method.get());
  auto flags = std::make_shared<OverPreset<pipeline::RegistrationOptions>>();
  AddRegistrationOptions(cmd, flags.get(), &a->nominal_rotation_deg);
  AddThreadsOption(cmd, &a->threads);
  out->push_back({cmd, [a, method, flags, sinks] {
                    a->options = Preset(*method);
                    flags->Apply(&a->options);
                    RunRegister(*a, sinks.print, sinks.log);
                  }});
}

}  // namespace twin::validation::cli
