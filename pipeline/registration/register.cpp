// Registration: RANSAC over the descriptors (descriptors.cpp), colored ICP (icp.cpp), the second
// opinion and the checks, from a prepared model (prepared_model.cpp). No PCL here: its features
// are in descriptors.cpp, its PLY reader in ply_reader.cpp.
#include "pipeline/registration/register.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <optional>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/descriptors.hpp"
#include "pipeline/registration/register_internal.hpp"

namespace twin::pipeline::registration_detail {
namespace {

using geom::kRadToDeg;

// Derived lengths (register.hpp, "Scale"): the model's (prepared_model.cpp) give the RANSAC grid
// v; a run's are multiples of v, most in the ratios of the skull's settings (v = 0.2 mm; its
// values in the comments), the geometric scale chosen on the generality test's objects
// (test_register_generality.cpp).
constexpr double kIcpReachVoxels[] = {4, 1.5, 0.75};  // 0.8, 0.3, 0.15 mm
constexpr double kInlierVoxels = 1.5;                 // 0.3 mm
constexpr double kGeometricScaleVoxels = 15;          // the skull's 1 mm is 5 v
// Target points that tell the RANSAC modes apart: every (n / kProbes)-th, so 16 to 31 of them.
constexpr size_t kProbes = 16;

Eigen::Isometry3d Kabsch(const Eigen::Matrix3Xd& src, const Eigen::Matrix3Xd& dst) {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.matrix() = Eigen::umeyama(src, dst, false);
  return t;
}

}  // namespace

double RmsApart(const Eigen::Isometry3d& a_target_from_source,
                const Eigen::Isometry3d& b_target_from_source, const io::ColoredCloud& target) {
  const Eigen::Isometry3d a = a_target_from_source.inverse(), b = b_target_from_source.inverse();
  const size_t stride = std::max<size_t>(1, target.points_mm.size() / 1000);
  double sum = 0;
  size_t n = 0;
  for (size_t i = 0; i < target.points_mm.size(); i += stride, ++n) {
    const Eigen::Vector3d p = target.points_mm[i].cast<double>();
    sum += (a * p - b * p).squaredNorm();
  }
  return n ? std::sqrt(sum / static_cast<double>(n)) : 0;
}

bool Registration::Fail(std::string why) {
  r_.success = false;
  r_.reason = std::move(why);
  r_.total_ms = Ms(t0_, std::chrono::steady_clock::now());
  return false;
}

void Registration::DeriveSettings() {
  UsedSettings& u = r_.used;
  const double v = mo_.voxel_mm;
  u.voxel_mm = v;
  u.normal_radius_mm = mo_.normal_radius_mm;
  u.feature_radius_mm = mo_.feature_radius_mm;
  u.icp_voxel_mm = mo_.icp_voxel_mm;
  u.icp_normal_radius_mm = mo_.icp_normal_radius_mm;
  u.icp_gradient_neighbours = mo_.icp_gradient_neighbours;  // derived: 16, N or -1 (all)
  u.inlier_mm = o_.ransac.inlier_mm > 0 ? o_.ransac.inlier_mm : kInlierVoxels * v;
  u.verify_reach_mm = o_.ransac.verify_reach_mm > 0 ? o_.ransac.verify_reach_mm : 2 * u.inlier_mm;
  u.icp_max_correspondence_mm = o_.icp_max_correspondence_mm;
  if (u.icp_max_correspondence_mm.empty()) {
    for (double k : kIcpReachVoxels) u.icp_max_correspondence_mm.push_back(k * v);
  }
  const std::vector<double>& reaches = u.icp_max_correspondence_mm;
  u.roi_max_correspondence_mm = o_.roi_max_correspondence_mm;
  if (u.roi_max_correspondence_mm.empty()) {
    u.roi_max_correspondence_mm.assign(reaches.end() - std::min<std::ptrdiff_t>(2, reaches.size()),
                                       reaches.end());
  }
  if (o_.roi_wide_start && u.roi_max_correspondence_mm.front() < reaches.front()) {
    u.roi_wide_max_correspondence_mm = u.roi_max_correspondence_mm;
    u.roi_wide_max_correspondence_mm.insert(u.roi_wide_max_correspondence_mm.begin(),
                                            reaches.front());
  }
  u.agreement_mm = o_.agreement_mm > 0 ? o_.agreement_mm : reaches.back();
  u.max_rmse_mm = o_.max_rmse_fraction * reaches.back();
  u.icp_geometric_scale_mm =
      o_.icp_geometric_scale_mm > 0 ? o_.icp_geometric_scale_mm : kGeometricScaleVoxels * v;
  u.target_viewpoint = o_.target_viewpoint ? *o_.target_viewpoint
                       : o_.constraint.enabled
                           ? Eigen::Vector3d(o_.constraint.nominal * mo_.viewpoint)
                           : mo_.viewpoint;
  u.model_extent_mm = m_.extent_mm;
  u.model_spacing_mm = m_.spacing_mm;
  target_labels_ = CarriesLabels(target_);
  // A model prepared with kAuto carries labels and has both kinds (PreparedModel).
  u.descriptor = mo_.descriptor == Descriptor::kAuto
                     ? (m_.labels && target_labels_ ? Descriptor::kLabelContext : Descriptor::kFpfh)
                     : mo_.descriptor;
  u.icp_same_class = o_.icp_classes == ClassRule::kOn ||
                     (o_.icp_classes == ClassRule::kAuto && m_.labels && target_labels_);
}

bool Registration::ThinTarget() {
  const double v = mo_.voxel_mm;
  r_.source_points = m_.thin.points_mm.size();
  thin_ = target_.points_mm.empty() ? io::ColoredCloud{} : VoxelDownsample(target_, v);
  r_.target_points = thin_.points_mm.size();
  if (thin_.points_mm.size() < o_.min_points) {
    return Fail(fmt::format("too few points: {} after thinning to {} mm, need {}",
                            thin_.points_mm.size(), v, o_.min_points));
  }
  if (r_.used.descriptor == Descriptor::kLabelContext && !target_labels_) {
    throw InputError(
        "target cloud carries no labels (none, or all 0) but the model was prepared for "
        "label-context descriptors only (use Descriptor::kAuto or kFpfh)");
  }
  if (o_.icp_classes == ClassRule::kOn && !(m_.labels && target_labels_)) {
    throw InputError(
        fmt::format("RegistrationOptions.icp_classes is kOn but the {} cloud carries no labels "
                    "(none, or all 0)",
                    m_.labels ? "target" : "model"));
  }
  same_class_ = r_.used.descriptor == Descriptor::kLabelContext;
  set_ = same_class_ ? m_.context.get() : m_.fpfh.get();
  return true;
}

// Correspondences: each target point to its nearest model point in descriptor space, within
// its class.
bool Registration::Correspond() {
  const Descriptors td = same_class_ ? LabelContext(thin_, mo_.feature_radius_mm)
                                     : Fpfh(thin_, mo_.normal_radius_mm, mo_.feature_radius_mm,
                                            r_.used.target_viewpoint, mo_.fpfh_colour_weight);
  cs_.reserve(td.kept.size());
  ct_.reserve(td.kept.size());
  for (size_t k = 0; k < td.kept.size(); ++k) {
    const uint8_t label = same_class_ ? LabelOf(thin_, td.kept[k]) : 0;
    const auto f = set_->features.find(label);
    size_t model_index = 0;
    float d2 = 0;
    if (f == set_->features.end() ||
        !f->second.Nearest(td.rows.row(static_cast<Eigen::Index>(k)).data(), &model_index, &d2))
      continue;
    cs_.push_back(m_.thin.points_mm[model_index].cast<double>());
    ct_.push_back(thin_.points_mm[td.kept[k]].cast<double>());
  }
  r_.correspondences = static_cast<int>(cs_.size());
  if (cs_.size() < 3)
    return Fail(fmt::format("no consensus: {} feature correspondences", cs_.size()));
  return true;
}

// RANSAC: three correspondences a hypothesis, prerejected by edge lengths and orientation and
// ranked by the correspondences it explains; the best few are then checked against the model
// itself (the share of target points with a model point of their class nearby), which tells a
// true pose from one that slides along a suture.
bool Registration::Ransac() {
  const size_t shortlist_size = static_cast<size_t>(o_.ransac.shortlist);
  {
    const size_t step = std::max<size_t>(1, thin_.points_mm.size() / kProbes);
    for (size_t i = 0; i < thin_.points_mm.size(); i += step) {
      probes_.push_back(thin_.points_mm[i].cast<double>());
    }
  }
  const std::vector<double>& reaches = r_.used.icp_max_correspondence_mm;
  cluster2_ = reaches.front() * reaches.front() * static_cast<double>(probes_.size());
  q_.resize(probes_.size());
  // The draws and their prerejection by edge lengths in draw order (cheap, and the generator's
  // sequence fixes them); the hypotheses and their inlier counts in parallel; the shortlist and
  // the modes again in draw order, so the result does not depend on the thread count.
  const std::vector<Draw> draws = Draws();
  for (const Draw& w : draws) {
    if (w.inliers < 0) continue;
    ++r_.ransac_iterations;
    if (w.inliers < 3) continue;
    const int inliers = w.inliers;
    const Eigen::Isometry3d& h = w.h;
    if (o_.second_opinion) AddMode(inliers, h);
    if (shortlist_.size() < shortlist_size || inliers > shortlist_.back().first) {
      if (shortlist_.size() == shortlist_size) shortlist_.pop_back();
      const auto at = std::upper_bound(shortlist_.begin(), shortlist_.end(), inliers,
                                       [](int v, const auto& e) { return v > e.first; });
      shortlist_.insert(at, {inliers, h});
    }
  }
  if (shortlist_.empty()) {
    return Fail(fmt::format("no consensus: no hypothesis of {} draws{} kept 3 correspondences",
                            o_.ransac.iterations,
                            o_.constraint.enabled ? " within the orientation bounds" : ""));
  }
  return true;
}

std::vector<Registration::Draw> Registration::Draws() const {
  std::mt19937_64 rng(o_.ransac.seed);
  std::uniform_int_distribution<size_t> pick(0, cs_.size() - 1);
  const double inlier2 = r_.used.inlier_mm * r_.used.inlier_mm;
  const double min_edge = 2 * mo_.voxel_mm;
  // The draws are kept whole: their storage is checked against the memory limit first.
  const double draws_mb = static_cast<double>(o_.ransac.iterations) * sizeof(Draw) / 1e6;
  if (const double limit_mb = io::MemoryLimitMb(0); draws_mb > limit_mb) {
    throw InputError(fmt::format(
        "RANSAC with {} iterations (--ransac-iterations) needs about {:.0f} MB for its draws, "
        "above the memory limit of {:.0f} MB",
        o_.ransac.iterations, draws_mb, limit_mb));
  }
  std::vector<Draw> draws;
  draws.reserve(static_cast<size_t>(o_.ransac.iterations));
  // Three distinct correspondences whose edges are long enough and agree in length.
  auto edges_agree = [&](const std::array<size_t, 3>& ids) {
    if (ids[0] == ids[1] || ids[1] == ids[2] || ids[0] == ids[2]) return false;
    for (int k = 0; k < 3; ++k) {
      const size_t i = ids[k], j = ids[(k + 1) % 3];
      const double ds = (cs_[i] - cs_[j]).norm(), dt = (ct_[i] - ct_[j]).norm();
      if (!(ds > min_edge && dt > min_edge &&
            std::min(ds, dt) >= o_.ransac.edge_similarity * std::max(ds, dt)))
        return false;
    }
    return true;
  };
  for (int it = 0; it < o_.ransac.iterations; ++it) {
    const size_t a = pick(rng), b = pick(rng), c = pick(rng);
    const std::array<size_t, 3> ids = {a, b, c};
    if (edges_agree(ids)) draws.push_back({ids, Eigen::Isometry3d::Identity()});
  }
  tbb::parallel_for(tbb::blocked_range<size_t>(0, draws.size(), 64),
                    [&](const tbb::blocked_range<size_t>& range) {
                      Eigen::Matrix3Xd s3(3, 3), t3(3, 3);
                      for (size_t d = range.begin(); d != range.end(); ++d) {
                        Draw& w = draws[d];
                        for (int k = 0; k < 3; ++k) {
                          s3.col(k) = cs_[w.ids[k]];
                          t3.col(k) = ct_[w.ids[k]];
                        }
                        w.h = Kabsch(s3, t3);
                        if (!w.h.matrix().allFinite() || !o_.constraint.Allows(w.h.linear()))
                          continue;
                        w.inliers = 0;
                        for (size_t i = 0; i < cs_.size(); ++i)
                          w.inliers += (w.h * cs_[i] - ct_[i]).squaredNorm() < inlier2;
                      }
                    });
  return draws;
}

void Registration::AddMode(int inliers, const Eigen::Isometry3d& h) {
  const size_t shortlist_size = static_cast<size_t>(o_.ransac.shortlist);
  if (modes_.size() == shortlist_size && inliers <= modes_.back().inliers) return;
  const Eigen::Isometry3d model_from_target = h.inverse();
  for (size_t i = 0; i < probes_.size(); ++i) q_[i] = model_from_target * probes_[i];
  for (size_t k = 0; k < modes_.size(); ++k) {
    double sum = 0;
    for (size_t i = 0; i < q_.size(); ++i) sum += (q_[i] - modes_[k].probes[i]).squaredNorm();
    if (sum > cluster2_) continue;
    if (inliers <= modes_[k].inliers) return;  // its cluster has a better one
    modes_.erase(modes_.begin() + static_cast<std::ptrdiff_t>(k));
    break;
  }
  if (modes_.size() == shortlist_size) modes_.pop_back();
  const auto at = std::upper_bound(modes_.begin(), modes_.end(), inliers,
                                   [](int v, const Mode& e) { return v > e.inliers; });
  modes_.insert(at, Mode{inliers, h, q_});
}

// Calls visit(d2) for every `every`-th target point with its squared distance to the nearest
// model point (of its class) after the model is moved by h; infinity without one.
template <class Visit>
void Registration::Probe(const Eigen::Isometry3d& h, size_t every, Visit&& visit) const {
  const Eigen::Isometry3d model_from_target = h.inverse();
  for (size_t i = 0; i < thin_.points_mm.size(); i += every) {
    float d2 = std::numeric_limits<float>::infinity();
    const auto p = set_->positions.find(same_class_ ? LabelOf(thin_, i) : 0);
    if (p != set_->positions.end()) {
      const Eigen::Vector3f q =
          (model_from_target * thin_.points_mm[i].cast<double>()).cast<float>();
      size_t id = 0;
      float e2 = 0;
      if (p->second.Nearest(q.data(), &id, &e2)) d2 = e2;
    }
    visit(d2);
  }
}

// The target points within the verification reach of the model moved by h.
int Registration::CheckScore(const Eigen::Isometry3d& h) const {
  int score = 0;
  Probe(h, stride_, [&](float d2) { score += d2 < reach2_; });
  return score;
}

// The mean over the target points (every `every`-th) of the squared distance to the model moved
// by h, each at most cap2: lower fits better, and it still tells apart poses that bring all the
// points within the cap.
double Registration::Misfit(const Eigen::Isometry3d& h, float cap2, size_t every) const {
  double sum = 0;
  size_t n = 0;
  Probe(h, every, [&](float d2) {
    sum += std::min(d2, cap2);
    ++n;
  });
  return n == 0 ? static_cast<double>(cap2) : sum / static_cast<double>(n);
}

void Registration::Rank() {
  stride_ =
      std::max<size_t>(1, thin_.points_mm.size() / static_cast<size_t>(o_.ransac.verify_samples));
  reach2_ = static_cast<float>(r_.used.verify_reach_mm * r_.used.verify_reach_mm);
  // Checked order: the best first; the next ones are fallbacks if ICP rejects a start.
  for (size_t k = 0; k < shortlist_.size(); ++k)
    ranked_.emplace_back(-CheckScore(shortlist_[k].second), k);
  std::stable_sort(ranked_.begin(), ranked_.end());
  t1_ = std::chrono::steady_clock::now();
  r_.ransac_ms = Ms(t0_, t1_);
}

// Colored ICP moves the (partial) target onto the (whole) model, coarse to fine, then the
// region's ICP. A start that ICP turns far away, or out of bounds, or that ends below the
// fitness or above the RMSE, was wrong: the next checked hypothesis is tried, up to max_starts.
bool Registration::RefineStarts() {
  fine_ = VoxelDownsample(target_, mo_.icp_voxel_mm);
  icp_options_ = o_.icp;
  icp_options_.same_class = r_.used.icp_same_class;
  icp_options_.geometric_scale_mm = r_.used.icp_geometric_scale_mm;
  const size_t starts = std::min(static_cast<size_t>(o_.max_starts), ranked_.size());
  std::string why;
  accepted_ = ranked_.size();
  for (size_t attempt = 0; attempt < starts && accepted_ == ranked_.size(); ++attempt) {
    const auto& [inliers, start] = shortlist_[ranked_[attempt].second];
    r_.ransac_inliers = inliers;
    r_.initial_target_from_source = start;
    r_.starts_tried = static_cast<int>(attempt + 1);
    best_ = Refine(start, nullptr);
    Adopt(best_);
    if (best_.rejection.empty()) {
      accepted_ = attempt;
    } else {
      why = best_.rejection;
    }
  }
  if (accepted_ == ranked_.size()) {
    r_.icp_ms = Ms(t1_, std::chrono::steady_clock::now());
    return Fail(fmt::format("{} (best {} RANSAC starts tried)", why, starts));
  }
  return true;
}

// `near` (the second opinion): stop after the stage that brings the pose within agreement_mm
// of it; the stages are those of RunIcpStages.
Registration::Refined Registration::Refine(const Eigen::Isometry3d& start,
                                           const Eigen::Isometry3d* near) {
  const std::vector<double>& reaches = r_.used.icp_max_correspondence_mm;
  Refined out;
  IcpResult icp;
  if (near == nullptr) {
    icp = RunIcpStages(fine_, *m_.icp, start.inverse(), icp_options_, reaches);
  } else {
    icp = Approach(start, *near, &out.joined);
  }
  // Colours that do not agree at the fit (random, or none) make the photometric term noise that
  // pulls the pose along the shape's weakest direction (a vault: 1 % of the size with random
  // colours): the last reach again, geometry alone.
  std::optional<FitQuality> quality;
  if (!out.joined && icp_options_.colored && icp.fitness > 0) {
    quality = EvaluateFit(fine_, *m_.icp, icp.target_from_source, reaches.back(),
                          icp_options_.same_class);
    if (quality->colour_agreement < kMinColourAgreement) {
      IcpOptions geometric = icp_options_;
      geometric.colored = false;
      const IcpResult g = RunIcpStages(fine_, *m_.icp, icp.target_from_source, geometric,
                                       std::vector<double>{reaches.back()});
      icp.iterations += g.iterations;
      if (g.fitness > 0) {
        icp.target_from_source = g.target_from_source;
        icp.fitness = g.fitness;
        icp.inlier_rmse_mm = g.inlier_rmse_mm;
        out.geometric = true;
        quality.reset();
      }
    }
  }
  r_.icp_iterations += icp.iterations;
  Eigen::Isometry3d model_from_target = icp.target_from_source;
  if (out.joined) {
    out.target_from_source = model_from_target.inverse();
    out.fitness = icp.fitness;
    out.rmse_mm = icp.inlier_rmse_mm;
    return out;
  }
  if (o_.roi_radius_mm > 0 && icp.fitness > 0) RefineRegion(&model_from_target, &out);
  out.target_from_source = model_from_target.inverse();
  out.fitness = icp.fitness;
  out.rmse_mm = icp.inlier_rmse_mm;
  Gate(start, icp, quality, &out);
  return out;
}

// The stages one reach at a time from `start`, stopping at the first that brings the pose
// within agreement_mm of `near` (*joined set).
IcpResult Registration::Approach(const Eigen::Isometry3d& start, const Eigen::Isometry3d& near,
                                 bool* joined) {
  IcpResult icp;
  icp.target_from_source = start.inverse();
  for (double reach : r_.used.icp_max_correspondence_mm) {
    const IcpResult stage = RunIcpStages(fine_, *m_.icp, icp.target_from_source, icp_options_,
                                         std::vector<double>{reach});
    icp.iterations += stage.iterations;
    icp.fitness = stage.fitness;
    icp.inlier_rmse_mm = stage.inlier_rmse_mm;
    if (stage.fitness == 0) break;
    icp.target_from_source = stage.target_from_source;
    if (RmsApart(icp.target_from_source.inverse(), near, fine_) <= r_.used.agreement_mm) {
      *joined = true;
      break;
    }
  }
  return icp;
}

// The region's ICP from the global fit (*model_from_target, which it replaces), where enough of
// the target lies within roi_radius_mm of roi_center_mm.
void Registration::RefineRegion(Eigen::Isometry3d* model_from_target, Refined* out) {
  const UsedSettings& u = r_.used;
  io::ColoredCloud local;
  const double r2 = o_.roi_radius_mm * o_.roi_radius_mm;
  for (size_t i = 0; i < fine_.points_mm.size(); ++i) {
    if ((*model_from_target * fine_.points_mm[i].cast<double>() - o_.roi_center_mm).squaredNorm() >
        r2)
      continue;
    local.points_mm.push_back(fine_.points_mm[i]);
    local.rgb.push_back(fine_.rgb[i]);
    if (!fine_.labels.empty()) local.labels.push_back(fine_.labels[i]);
  }
  if (local.points_mm.size() < o_.min_points) return;
  IcpOptions roi_icp = icp_options_;
  roi_icp.lambda_geometric = o_.roi_lambda_geometric;
  IcpResult l =
      RunIcpStages(local, *m_.icp, *model_from_target, roi_icp, u.roi_max_correspondence_mm);
  r_.icp_iterations += l.iterations;
  if (!u.roi_wide_max_correspondence_mm.empty()) {
    // The same region from a wider first stage: a start far off along the vault (another
    // individual's global compromise) can stop short in a local minimum at the region's
    // own reaches. Both end at the same last reach, so their fitness compares.
    const IcpResult w =
        RunIcpStages(local, *m_.icp, *model_from_target, roi_icp, u.roi_wide_max_correspondence_mm);
    r_.icp_iterations += w.iterations;
    out->roi_wide = w.fitness > l.fitness;
    if (out->roi_wide) l = w;
  }
  *model_from_target = l.target_from_source;
  out->roi_fitness = l.fitness;
  out->roi_points = local.points_mm.size();
}

// The gates of a refined start (its pose and figures filled in): its rejection, or its quality.
void Registration::Gate(const Eigen::Isometry3d& start, const IcpResult& icp,
                        const std::optional<FitQuality>& quality, Refined* out) const {
  if (!out->target_from_source.matrix().allFinite()) {
    out->rejection = "divergence: ICP gave a non-finite pose";
    return;
  }
  const Eigen::Isometry3d step = out->target_from_source * start.inverse();
  const double moved_deg = Eigen::AngleAxisd(step.linear()).angle() * kRadToDeg;
  if (moved_deg > o_.max_icp_turn_deg) {
    out->rejection =
        fmt::format("divergence: ICP turned {:.1f} deg away from its start", moved_deg);
  } else if (!o_.constraint.Allows(out->target_from_source.linear())) {
    double twist = 0, tilt = 0;
    OrientationConstraint::Decompose(
        out->target_from_source.linear() * o_.constraint.nominal.transpose(), &twist, &tilt);
    out->out_of_bounds = true;
    out->rejection = fmt::format(
        "out of the orientation bounds: twist {:.1f} deg, tilt {:.1f} deg from the nominal "
        "rotation (bounds {:g}, {:g})",
        twist, tilt, o_.constraint.max_twist_deg, o_.constraint.max_tilt_deg);
  } else if (out->fitness < o_.min_fitness) {
    out->rejection = fmt::format("no consensus: fitness {:.3f} after ICP, need {:.3f}",
                                 out->fitness, o_.min_fitness);
  } else if (out->rmse_mm > r_.used.max_rmse_mm) {
    out->rejection = fmt::format("no consensus: inlier RMSE {:.4g} mm after ICP, need <= {:.4g}",
                                 out->rmse_mm, r_.used.max_rmse_mm);
  } else {
    // The global fit's, before the region's ICP where that ran: it refines locally, and its
    // conditioning and colour agreement are the shape's.
    out->quality =
        quality ? *quality
                : EvaluateFit(fine_, *m_.icp, icp.target_from_source,
                              r_.used.icp_max_correspondence_mm.back(), icp_options_.same_class);
  }
}

// The result takes a refined start's pose and figures.
void Registration::Adopt(const Refined& x) {
  r_.target_from_source = x.target_from_source;
  r_.geometric_last_reach = x.geometric;
  r_.fitness = x.fitness;
  r_.inlier_rmse_mm = x.rmse_mm;
  r_.roi_fitness = x.roi_fitness;
  r_.roi_points = x.roi_points;
  r_.roi_wide = x.roi_wide;
}

void Registration::Finish() {
  r_.icp_ms = Ms(t1_, std::chrono::steady_clock::now());
  if (r_.second_opinion == SecondOpinion::kAmbiguous) {
    r_.ambiguous = true;
    Fail(fmt::format(
        "ambiguous: two poses {:.4g} mm apart (RMS) both verified, with fitness {:.3f} and {:.3f} "
        "(the other from {})",
        r_.second_distance_mm, r_.fitness, r_.second_fitness, r_.second_origin));
    return;
  }
  r_.success = true;
  r_.total_ms = Ms(t0_, std::chrono::steady_clock::now());
}

RegistrationResult Registration::Run() {
  DeriveSettings();
  if (!ThinTarget() || !Correspond() || !Ransac()) return std::move(r_);
  Rank();
  if (!RefineStarts()) return std::move(r_);
  if (o_.second_opinion) {
    // The second opinion: the best checked mode apart from the accepted pose, if it explains
    // enough of the target; then the accepted pose's half turns.
    RivalModes();
    HalfTurns();
  }
  r_.conditioning = best_.quality.conditioning;
  r_.colour_agreement = best_.quality.colour_agreement;
  if (ContinuousSymmetry()) Finish();
  return std::move(r_);
}

}  // namespace twin::pipeline::registration_detail

namespace twin::pipeline {

RegistrationResult Register(const PreparedModel& model, const io::ColoredCloud& target,
                            const RegistrationOptions& o) {
  const auto t0 = std::chrono::steady_clock::now();
  o.Check();
  if (!(o.model == ModelOptions{}) && !(o.model == model.given()) && !(o.model == model.options()))
    throw InputError(
        "RegistrationOptions.model differs from the options the model was prepared with, and "
        "Register cannot change them: prepare the model with these options "
        "(PreparedModel(source, options))");
  registration_detail::CheckFinite(target, "target cloud");
  return registration_detail::Registration(model.impl(), target, o, t0).Run();
}

}  // namespace twin::pipeline
