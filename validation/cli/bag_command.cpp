// `mscs-twin bag`: a render folder as a ROS 2 (MCAP) or ROS 1 bag; the work is
// validation/bag/frame_bag.
#include <fmt/format.h>

#include <memory>

#include "validation/bag/frame_bag.hpp"
#include "validation/cli/cli.hpp"

namespace twin::validation::cli {

namespace {
struct BagArgs {
  std::filesystem::path render_dir, out;
  BagExportOptions o;
  double chunk_mb = 8;
};
}  // namespace

void AddBagCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<BagArgs>();
  CLI::App* cmd = app.add_subcommand(
      "bag", "A render folder as a ROS bag: FILE.mcap (ROS 2, CDR, indexed) or FILE.bag (ROS 1)");
  cmd->add_option("render_dir", a->render_dir, "A folder `render --out` wrote")->required();
  cmd->add_option("--out", a->out, "The bag: .mcap or .bag")->required();
  AddNumber(cmd, "--fps", &a->o.fps, 0.001, 1e6,
            "Frame rate of the stamps (default: the scene's "
            "sequence.fps, else 15)");
  cmd->add_option("--compression", a->o.write.compression,
                  "Chunk compression: zstd (MCAP's default), lz4 (ROS 1's default), bz2 (ROS 1), "
                  "none")
      ->check(CLI::IsMember({"zstd", "lz4", "bz2", "none"}));
  AddNumber(cmd, "--chunk-mb", &a->chunk_mb, 0.01, 1024, "Uncompressed MB a chunk holds (8)");
  AddNumber(cmd, "--zstd-level", &a->o.write.zstd_level, 1, 19, "zstd's level (1: fastest)");
  out->push_back({cmd, [a, sinks] {
                    a->o.write.chunk_bytes = static_cast<uint64_t>(a->chunk_mb * 1e6);
                    const BagExportResult r = ExportRender(a->render_dir, a->out, a->o, sinks.log);
                    sinks.log(fmt::format("bag: {} frames, {} messages at {} fps -> {}", r.frames,
                                          r.messages, r.fps, a->out.string()));
                  }});
}

}  // namespace twin::validation::cli
