#include "validation/experiments/fidelity.hpp"

#include <Eigen/Dense>
#include <cmath>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/specimen.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"

namespace twin::validation {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// The comparison grid over the window.
struct Window {
  std::vector<Eigen::Vector2d> points;
};

Window MakeWindow(const FidelityOptions& o) {
  Window w;
  for (double y = -o.caudal_mm; y <= o.rostral_mm + 1e-9; y += o.spacing_mm) {
    for (double x = -o.lateral_mm; x <= o.lateral_mm + 1e-9; x += o.spacing_mm)
      w.points.emplace_back(x, y);
  }
  return w;
}

std::vector<double> Heights(const sim::SkullSurface& s, const Window& w) {
  std::vector<double> h;
  h.reserve(w.points.size());
  for (const Eigen::Vector2d& p : w.points)
    h.push_back(s.Contains(p.x(), p.y()) ? s.OuterHeight(p.x(), p.y()) : kNaN);
  return h;
}

// RMS of a - b where both are finite; *coverage: the share of points where they are.
double RmsDifference(const std::vector<double>& a, const std::vector<double>& b, double* coverage) {
  double ss = 0;
  size_t n = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    if (std::isfinite(a[i]) && std::isfinite(b[i])) {
      ss += (a[i] - b[i]) * (a[i] - b[i]);
      ++n;
    }
  }
  if (coverage != nullptr) *coverage = a.empty() ? 0 : static_cast<double>(n) / a.size();
  return n > 0 ? std::sqrt(ss / n) : kNaN;
}

// The model's heights are linear in (rostral drop, caudal drop, bulge, q, r) with q x^2 + r x^4
// the lateral fall; fits them by least squares with bregma-lambda from the skull.
ShapeFit FitShape(const std::vector<double>& heights, const Window& w, double lambda_y_mm) {
  sim::SkullParams base = sim::SkullParams::FromSeed(0);
  base.lambda_y_mm = lambda_y_mm;
  auto with = [&](double rostral, double caudal, double bulge, double lateral, double quartic) {
    sim::SkullParams p = base;
    p.rostral_drop_mm = rostral;
    p.caudal_drop_mm = caudal;
    p.bulge_mm = bulge;
    p.lateral_drop_mm = lateral;
    p.lateral_quartic = quartic;
    return sim::SkullModel(p);
  };
  const sim::SkullModel m0 = with(0, 0, 0, 0, 0);
  // Unit parameters: lateral 16 with quartic 0 is q = 1; lateral 256 with quartic 1 is r = 1.
  const sim::SkullModel basis[5] = {with(1, 0, 0, 0, 0), with(0, 1, 0, 0, 0), with(0, 0, 1, 0, 0),
                                    with(0, 0, 0, 16, 0), with(0, 0, 0, 256, 1)};
  Eigen::Matrix<double, 5, 5> ata = Eigen::Matrix<double, 5, 5>::Zero();
  Eigen::Matrix<double, 5, 1> atb = Eigen::Matrix<double, 5, 1>::Zero();
  std::vector<std::pair<size_t, Eigen::Matrix<double, 5, 1>>> rows;
  for (size_t i = 0; i < w.points.size(); ++i) {
    if (!std::isfinite(heights[i])) continue;
    const Eigen::Vector2d& p = w.points[i];
    const double h0 = m0.OuterHeight(p.x(), p.y());
    Eigen::Matrix<double, 5, 1> a;
    for (int k = 0; k < 5; ++k) a[k] = basis[k].OuterHeight(p.x(), p.y()) - h0;
    ata += a * a.transpose();
    atb += a * (heights[i] - h0);
    rows.emplace_back(i, a);
  }
  ShapeFit f;
  f.bregma_lambda_mm = -lambda_y_mm;
  if (rows.size() < 50) return f;
  const Eigen::Matrix<double, 5, 1> t = ata.ldlt().solve(atb);
  f.rostral_drop_mm = t[0];
  f.caudal_drop_mm = t[1];
  f.bulge_mm = t[2];
  f.lateral_drop_mm = 16 * t[3] + 256 * t[4];
  f.lateral_quartic = f.lateral_drop_mm != 0 ? 256 * t[4] / f.lateral_drop_mm : 0;
  double ss = 0;
  for (const auto& [i, a] : rows) {
    const Eigen::Vector2d& p = w.points[i];
    const double r = m0.OuterHeight(p.x(), p.y()) + a.dot(t) - heights[i];
    ss += r * r;
  }
  f.rms_mm = std::sqrt(ss / rows.size());
  return f;
}

nlohmann::json ToJson(const Outline& o) {
  return {{"width_at_bregma_mm", o.width_at_bregma_mm},
          {"width_at_lambda_mm", o.width_at_lambda_mm},
          {"length_mm", o.length_mm},
          {"rostral_mm", o.rostral_mm},
          {"caudal_mm", o.caudal_mm}};
}

nlohmann::json ToJson(const ShapeFit& f) {
  return {{"rostral_drop_mm", f.rostral_drop_mm},
          {"caudal_drop_mm", f.caudal_drop_mm},
          {"lateral_drop_mm", f.lateral_drop_mm},
          {"lateral_quartic", f.lateral_quartic},
          {"bulge_mm", f.bulge_mm},
          {"bregma_lambda_mm", f.bregma_lambda_mm},
          {"rms_mm", f.rms_mm}};
}

}  // namespace

void FidelityOptions::Check() const {
  if (skulls.empty()) throw InputError("fidelity: give at least one skull folder (--skulls)");
  if (out_dir.empty()) throw InputError("FidelityOptions.out_dir is empty");
  if (template_seed < 0) throw InputError("FidelityOptions.template_seed must be >= 0");
  if (!(lateral_mm > 0 && rostral_mm > 0 && caudal_mm > 0))
    throw InputError("FidelityOptions: the window's extents must be > 0");
  if (!(spacing_mm >= 0.01 && spacing_mm <= 1))
    throw InputError("FidelityOptions.spacing_mm must be in [0.01, 1]");
}

Outline MeasureOutline(const sim::SkullSurface& s, double lambda_y_mm, double step) {
  // From bregma's line outwards while the surface lasts.
  auto extent = [&](double x0, double y0, double dx, double dy) {
    double t = 0;
    while (t < 100 && s.Contains(x0 + (t + step) * dx, y0 + (t + step) * dy)) t += step;
    return t;
  };
  Outline o;
  o.width_at_bregma_mm = extent(0, 0, 1, 0) + extent(0, 0, -1, 0);
  o.width_at_lambda_mm = extent(0, lambda_y_mm, 1, 0) + extent(0, lambda_y_mm, -1, 0);
  o.rostral_mm = extent(0, 0, 0, 1);
  o.caudal_mm = extent(0, 0, 0, -1);
  o.length_mm = o.rostral_mm + o.caudal_mm;
  return o;
}

FidelityResult RunFidelity(const FidelityOptions& o, const Log& log) {
  o.Check();
  io::CreateOutputFolder(o.out_dir);  // before the work: a file in the way costs nothing
  const Window w = MakeWindow(o);
  FidelityResult res;
  res.procedural = sim::SkullParams::FromSeed(o.template_seed);
  const sim::SkullModel proc(res.procedural);
  const std::vector<double> h_proc = Heights(proc, w);
  res.procedural_outline = MeasureOutline(proc, res.procedural.lambda_y_mm);
  std::vector<std::vector<double>> heights;
  std::vector<double> lambda_ys;
  std::vector<std::shared_ptr<const sim::SkullSurface>> surfaces;
  for (const std::filesystem::path& dir : o.skulls) {
    const sim::SkullSpecimen s = sim::FolderSpecimen(dir);
    FidelitySkull k;
    k.name =
        dir.filename().empty() ? dir.parent_path().filename().string() : dir.filename().string();
    const double lambda_y = s.landmarks.at("lambda").y();
    surfaces.push_back(s.surface);
    heights.push_back(Heights(*s.surface, w));
    lambda_ys.push_back(lambda_y);
    k.outline = MeasureOutline(*s.surface, lambda_y);
    k.fit = FitShape(heights.back(), w, lambda_y);
    k.rms_vs_procedural_mm = RmsDifference(heights.back(), h_proc, &k.coverage);
    log(
        fmt::format("fidelity {}: {:.3f} mm RMS against the procedural skull over {:.0f}% of the "
                    "window; fitted shape {:.3f} mm RMS",
                    k.name, k.rms_vs_procedural_mm, 100 * k.coverage, k.fit.rms_mm));
    res.skulls.push_back(k);
  }
  // The mean vault, where every skull has one.
  std::vector<double> mean(w.points.size(), 0.0);
  for (size_t i = 0; i < w.points.size(); ++i) {
    for (const std::vector<double>& h : heights) mean[i] += h[i] / heights.size();  // NaN spreads
  }
  res.rms_mean_vs_procedural_mm = RmsDifference(mean, h_proc, &res.mean_coverage);
  double lambda_mean = 0;
  for (double l : lambda_ys) lambda_mean += l / lambda_ys.size();
  res.mean_fit = FitShape(mean, w, lambda_mean);
  // Mean and spread of the per-skull fits and outlines.
  auto stat = [&](auto get, double* m, double* sd) {
    double s = 0, ss = 0;
    for (const FidelitySkull& k : res.skulls) s += get(k);
    *m = s / res.skulls.size();
    for (const FidelitySkull& k : res.skulls) ss += (get(k) - *m) * (get(k) - *m);
    *sd = res.skulls.size() > 1 ? std::sqrt(ss / (res.skulls.size() - 1)) : 0;
  };
  double unused = 0;
  stat([](const FidelitySkull& k) { return k.fit.rostral_drop_mm; }, &unused,
       &res.std_fit.rostral_drop_mm);
  stat([](const FidelitySkull& k) { return k.fit.caudal_drop_mm; }, &unused,
       &res.std_fit.caudal_drop_mm);
  stat([](const FidelitySkull& k) { return k.fit.lateral_drop_mm; }, &unused,
       &res.std_fit.lateral_drop_mm);
  stat([](const FidelitySkull& k) { return k.fit.lateral_quartic; }, &unused,
       &res.std_fit.lateral_quartic);
  stat([](const FidelitySkull& k) { return k.fit.bulge_mm; }, &unused, &res.std_fit.bulge_mm);
  stat([](const FidelitySkull& k) { return k.fit.bregma_lambda_mm; }, &unused,
       &res.std_fit.bregma_lambda_mm);
  stat([](const FidelitySkull& k) { return k.outline.width_at_bregma_mm; },
       &res.mean_outline.width_at_bregma_mm, &res.std_outline.width_at_bregma_mm);
  stat([](const FidelitySkull& k) { return k.outline.width_at_lambda_mm; },
       &res.mean_outline.width_at_lambda_mm, &res.std_outline.width_at_lambda_mm);
  stat([](const FidelitySkull& k) { return k.outline.length_mm; }, &res.mean_outline.length_mm,
       &res.std_outline.length_mm);
  stat([](const FidelitySkull& k) { return k.outline.rostral_mm; }, &res.mean_outline.rostral_mm,
       &res.std_outline.rostral_mm);
  stat([](const FidelitySkull& k) { return k.outline.caudal_mm; }, &res.mean_outline.caudal_mm,
       &res.std_outline.caudal_mm);

  std::vector<std::vector<std::string>> rows;
  for (const FidelitySkull& k : res.skulls) {
    rows.push_back(
        {k.name, fmt::format("{:.4f}", k.rms_vs_procedural_mm), fmt::format("{:.3f}", k.coverage),
         fmt::format("{:.3f}", k.outline.width_at_bregma_mm),
         fmt::format("{:.3f}", k.outline.width_at_lambda_mm),
         fmt::format("{:.3f}", k.outline.length_mm), fmt::format("{:.4f}", k.fit.rostral_drop_mm),
         fmt::format("{:.4f}", k.fit.caudal_drop_mm), fmt::format("{:.4f}", k.fit.lateral_drop_mm),
         fmt::format("{:.4f}", k.fit.lateral_quartic), fmt::format("{:.4f}", k.fit.bulge_mm),
         fmt::format("{:.4f}", k.fit.bregma_lambda_mm), fmt::format("{:.4f}", k.fit.rms_mm)});
  }
  report::WriteCsv(
      o.out_dir / "fidelity.csv",
      {"skull", "rms_vs_procedural_mm", "coverage", "width_at_bregma_mm", "width_at_lambda_mm",
       "length_mm", "fit_rostral_drop_mm", "fit_caudal_drop_mm", "fit_lateral_drop_mm",
       "fit_lateral_quartic", "fit_bulge_mm", "bregma_lambda_mm", "fit_rms_mm"},
      rows);
  // Profiles: along the midline and across the vault midway between bregma and lambda.
  report::LinePlot mid{"Dorsal midline (x = 0)", "y from bregma, rostral + (mm)", "z (mm)", {}};
  report::LinePlot lat{fmt::format("Across the vault at y = {:.1f} mm", lambda_mean / 2),
                       "x from the midline, right + (mm)",
                       "z (mm)",
                       {}};
  auto profiles = [&](const std::string& name, const sim::SkullSurface& s) {
    report::Series a{name, {}, {}, report::Series::Style::kLines},
        b{name, {}, {}, report::Series::Style::kLines};
    for (double y = -o.caudal_mm; y <= o.rostral_mm; y += 0.05) {
      a.x.push_back(y);
      a.y.push_back(s.Contains(0, y) ? s.OuterHeight(0, y) : kNaN);
    }
    for (double x = -o.lateral_mm; x <= o.lateral_mm; x += 0.05) {
      b.x.push_back(x);
      b.y.push_back(s.Contains(x, lambda_mean / 2) ? s.OuterHeight(x, lambda_mean / 2) : kNaN);
    }
    mid.series.push_back(a);
    lat.series.push_back(b);
  };
  for (size_t i = 0; i < surfaces.size(); ++i) profiles(res.skulls[i].name, *surfaces[i]);
  profiles(fmt::format("procedural seed {}", o.template_seed), proc);
  report::WriteLinePlot(o.out_dir / "fidelity_midline.png", mid);
  report::WriteLinePlot(o.out_dir / "fidelity_lateral.png", lat);
  log(fmt::format(
      "fidelity: the strain mean is {:.3f} mm RMS from the procedural skull (seed "
      "{}) over {:.0f}% of the window; fitted to the mean: rostral drop {:.3f}, "
      "caudal drop {:.3f}, lateral drop {:.3f} (quartic {:.2f}), bulge {:.3f} mm, "
      "{:.3f} mm RMS",
      res.rms_mean_vs_procedural_mm, o.template_seed, 100 * res.mean_coverage,
      res.mean_fit.rostral_drop_mm, res.mean_fit.caudal_drop_mm, res.mean_fit.lateral_drop_mm,
      res.mean_fit.lateral_quartic, res.mean_fit.bulge_mm, res.mean_fit.rms_mm));
  return res;
}

nlohmann::json ToJson(const FidelityResult& r) {
  nlohmann::json skulls = nlohmann::json::array();
  for (const FidelitySkull& k : r.skulls) {
    skulls.push_back({{"name", k.name},
                      {"rms_vs_procedural_mm", k.rms_vs_procedural_mm},
                      {"coverage", k.coverage},
                      {"outline", ToJson(k.outline)},
                      {"fit", ToJson(k.fit)}});
  }
  return {{"skulls", skulls},
          {"rms_mean_vs_procedural_mm", r.rms_mean_vs_procedural_mm},
          {"mean_coverage", r.mean_coverage},
          {"outline",
           {{"procedural", ToJson(r.procedural_outline)},
            {"mean", ToJson(r.mean_outline)},
            {"std", ToJson(r.std_outline)}}},
          {"fit_to_mean", ToJson(r.mean_fit)},
          {"fit_std", ToJson(r.std_fit)},
          {"frame", "skull (origin bregma, +x right, +y rostral, +z dorsal), mm"}};
}

}  // namespace twin::validation
