// `mscs-twin score disparity|depth|registration|segmentation`: the commands' options; the work is
// validation/score/score_files.
#include <memory>
#include <string>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "validation/cli/cli.hpp"
#include "validation/score/score_files.hpp"

namespace twin::validation::cli {

void AddScoreCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  CLI::App* group = app.add_subcommand(
      "score", "Score an estimate any program wrote against the exact ground truth");
  group->require_subcommand(1);
  auto image_command = [&](const char* name, const char* help) {
    auto a = std::make_shared<ScoreImageArgs>();
    CLI::App* cmd = group->add_subcommand(name, help);
    cmd->add_option("--frame", a->frame, "A rendered frame folder (frame_NNNN of `render`)")
        ->required();
    cmd->add_option("--estimate", a->estimate, "The estimate's file")->required();
    cmd->add_option("--json", a->json, "Also write the figures here");
    return std::make_pair(cmd, a);
  };
  {
    auto [cmd, a] = image_command("disparity", "Disparity map: bad-0.5/1/2, RMSE, median, valid");
    cmd->add_option("--sign", a->sign, "left-minus-right (x_l - x_r, default) or right-minus-left")
        ->check(CLI::IsMember({"left-minus-right", "right-minus-left"}));
    AddNumber(cmd, "--scale", &a->scale, 1e-9, 1e9,
              "Integer images: disparity = pixel / scale (0 invalid)");
    out->push_back({cmd, [a = a, sinks] { RunScoreDisparity(*a, sinks.print); }});
  }
  {
    auto [cmd, a] =
        image_command("depth", "Depth map (TIFF, PNG, .npy) or cloud (PLY): errors, mm");
    cmd->add_option("--frame-of", a->frame_of, "cam_left (z in the left camera, default) or lm")
        ->check(CLI::IsMember({"cam_left", "lm"}));
    cmd->add_option("--offset", a->offset,
                    "none or median: remove a constant first (default: median for lm)")
        ->check(CLI::IsMember({"none", "median"}));
    AddNumber(cmd, "--scale", &a->scale, 1e-9, 1e9,
              "Integer images: depth = pixel / scale (0 invalid)");
    out->push_back({cmd, [a = a, sinks] { RunScoreDepth(*a, sinks.print); }});
  }
  {
    auto [cmd, a] = image_command("segmentation", "Class-id label image: per-class and mean IoU");
    out->push_back({cmd, [a = a, sinks] { RunScoreSegmentation(*a, sinks.print); }});
  }
  auto r = std::make_shared<ScoreRegistrationArgs>();
  CLI::App* reg = group->add_subcommand(
      "registration", "Poses of a skull model per frame: e_t, e_r, bregma, lambda, rim");
  reg->add_option("--sequence", r->sequence, "A rendered sequence folder (`render` output)")
      ->required();
  reg->add_option("--estimates", r->estimates, "poses.json or poses.csv")->required();
  reg->add_option("--model-dir", r->model_dir, "The registered model's `mscs-twin skull` folder")
      ->required();
  reg->add_option("--specimen-dir", r->specimen_dir,
                  "The rendered specimen's folder, when the model is another skull (a template)");
  reg->add_option("--object", r->object, "The skull's object name in poses.json (skull)");
  reg->add_option("--frame-of", r->frame_of, "cam_left (default), lm or lm_desheared")
      ->check(CLI::IsMember({"cam_left", "lm", "lm_desheared"}));
  reg->add_option("--calib", r->calib, "The linear model's calibration file (lm frames)");
  reg->add_option("--json", r->json, "Also write the figures here");
  out->push_back({reg, [r, sinks] { RunScoreRegistration(*r, sinks.print); }});
}

}  // namespace twin::validation::cli
