#include "validation/experiments/specular.hpp"

#include <algorithm>
#include <memory>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"

namespace twin::validation {
namespace fs = std::filesystem;

void SpecularOptions::Check() const {
  ExperimentOptions::Check();
  if (specular.empty() || shininess.empty())
    throw InputError("--specular and --shininess need at least one value each");
  for (double s : specular) {
    if (!(s >= 0 && s <= 10)) throw InputError(fmt::format("--specular {} is not in [0, 10]", s));
  }
  for (double n : shininess) {
    if (!(n >= 1 && n <= 10000))
      throw InputError(fmt::format("--shininess {} is not in [1, 10000]", n));
  }
  if (object < 0) throw InputError(fmt::format("--object must be >= 0, got {}", object));
}

SpecularResult RunSpecularSweep(const sim::Scene& base, const SpecularOptions& o, const Log& log) {
  o.Check();
  if (o.object >= static_cast<int>(base.objects.size())) {
    throw InputError(fmt::format("{}: --object {} but the scene has {} objects", base.source,
                                 o.object, base.objects.size()));
  }
  io::CreateOutputFolder(o.out_dir);
  // The targets do not depend on the specimen's material: one calibration serves every cell.
  auto cal = o.calibration ? o.calibration
                           : std::make_shared<const Calibrations>(
                                 Calibrate(base, o.sgbm, o.out_dir, Pinhole::kNone, log));
  SpecularResult r;
  r.calibration = cal->report;
  std::vector<std::vector<std::string>> rows;
  using Style = report::Series::Style;
  report::LinePlot rmse{"Depth RMSE against the specimen's specular weight",
                        "specular weight",
                        "depth RMSE (mm)",
                        {}};
  report::LinePlot valid{"Valid pixels against the specimen's specular weight",
                         "specular weight",
                         "valid pixels (%)",
                         {}};
  const size_t total = o.specular.size() * o.shininess.size();
  for (double n : o.shininess) {
    report::Series sr{fmt::format("shininess {:g}", n), {}, {}, Style::kLinesPoints};
    report::Series sv = sr;
    for (double s : o.specular) {
      sim::Scene scene = base;
      sim::Material& m = scene.objects[static_cast<size_t>(o.object)].mesh.material;
      m.specular = s;
      m.shininess = n;
      ExperimentOptions cell = o;
      cell.calibration = cal;
      cell.out_dir = o.out_dir / "cells" / fmt::format("s{:g}_n{:g}", s, n);
      const Log quiet = [](const std::string&) {};
      const DepthMapResult d = RunDepthMap(scene, cell, quiet);
      SpecularCell c{s, n, d.rmse_mm, d.p95_abs_mm, d.valid_fraction, d.disparity_rmse_px};
      r.cells.push_back(c);
      if (r.cells.size() == 1 || s > r.wettest.specular ||
          (s == r.wettest.specular && c.rmse_mm > r.wettest.rmse_mm)) {
        r.wettest = c;
      }
      rows.push_back({fmt::format("{:g}", s), fmt::format("{:g}", n),
                      fmt::format("{:.5f}", c.rmse_mm), fmt::format("{:.5f}", c.p95_abs_mm),
                      fmt::format("{:.4f}", c.valid_fraction),
                      fmt::format("{:.4f}", c.disparity_rmse_px)});
      sr.x.push_back(s);
      sr.y.push_back(c.rmse_mm);
      sv.x.push_back(s);
      sv.y.push_back(100 * c.valid_fraction);
      log(fmt::format("specular {}/{}: weight {:g}, shininess {:g}: RMSE {:.4f} mm, valid {:.1f}%",
                      r.cells.size(), total, s, n, c.rmse_mm, 100 * c.valid_fraction));
    }
    rmse.series.push_back(std::move(sr));
    valid.series.push_back(std::move(sv));
  }
  report::WriteCsv(
      o.out_dir / "specular.csv",
      {"specular", "shininess", "rmse_mm", "p95_abs_mm", "valid_fraction", "disparity_rmse_px"},
      rows);
  report::WriteLinePlot(o.out_dir / "specular_rmse.png", rmse);
  report::WriteLinePlot(o.out_dir / "specular_valid.png", valid);
  return r;
}

namespace {
nlohmann::json CellJson(const SpecularCell& c) {
  return {{"specular", c.specular},
          {"shininess", c.shininess},
          {"rmse_mm", c.rmse_mm},
          {"p95_abs_mm", c.p95_abs_mm},
          {"valid_fraction", c.valid_fraction},
          {"disparity_rmse_px", c.disparity_rmse_px}};
}
}  // namespace

nlohmann::json ToJson(const SpecularResult& r) {
  nlohmann::json cells = nlohmann::json::array();
  for (const SpecularCell& c : r.cells) cells.push_back(CellJson(c));
  return {{"cells", cells}, {"wettest", CellJson(r.wettest)}, {"calibration", r.calibration}};
}

}  // namespace twin::validation
