// The second opinion of a registration run (register.cpp): the RANSAC modes and the half turns
// of the accepted pose refined and judged as rivals, and the check for a continuous symmetry.
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <utility>
#include <vector>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/registration/register.hpp"
#include "pipeline/registration/register_internal.hpp"

namespace twin::pipeline::registration_detail {
namespace {

// The geometry leaves the pose free (FitQuality::conditioning below this) and the colours do not
// fix it (agreement below kMinColourAgreement): ambiguous. A plane gives 0 and a hemisphere
// 6e-5 to 1e-4 with up to 0.2 % noise (the half turns and RANSAC rivals catch it as well); the
// least of the determinable shapes of the registration table, the default scene's dome on its
// plate, 2e-4, and a skull's vault 2e-3.
constexpr double kMinConditioning = 1e-4;
constexpr double kSettledColourAgreement = 0.8;  // no half-turn rivals above this
constexpr int kGeometryOnlyRivals = 8;  // RANSAC modes refined where geometry alone decides
// The half turns' scan (Registration::HalfTurnStart): axes tilted from the principal axes by
// these (deg), and its misfit measured on every kHalfTurnScanThinning-th of the check's points.
constexpr double kHalfTurnTiltsDeg[] = {0, -8, 8, -16, 16};
constexpr size_t kHalfTurnScanThinning = 4;
constexpr int kHalfTurnRestarts = 2;  // the half turns of a pose a half turn replaced

// The rank of a second opinion's verdict in the record (Registration::Judge): an earlier rival's
// record stays unless the new one says more.
int Weight(SecondOpinion s) {
  switch (s) {
    case SecondOpinion::kAmbiguous:
      return 5;
    case SecondOpinion::kBetter:
      return 4;
    case SecondOpinion::kWorse:
      return 3;
    case SecondOpinion::kRejected:
      return 2;
    case SecondOpinion::kAgrees:
      return 1;
    default:
      return 0;
  }
}

}  // namespace

// Another pose that passed every gate, apart from `a`: fitness first; at comparable fitness the
// colours, when they agree with one pose clearly better; else as good (ambiguous).
SecondOpinion Registration::Compare(const Refined& a, const Refined& other) const {
  if (other.fitness > a.fitness + o_.ambiguity_fitness) return SecondOpinion::kBetter;
  if (other.fitness < a.fitness - o_.ambiguity_fitness) return SecondOpinion::kWorse;
  const double ca = a.quality.colour_agreement, cb = other.quality.colour_agreement;
  if (std::max(ca, cb) >= kMinColourAgreement && std::abs(ca - cb) >= kColourAgreementMargin)
    return cb > ca ? SecondOpinion::kBetter : SecondOpinion::kWorse;
  return SecondOpinion::kAmbiguous;
}

// Judges one rival against `best_` (adopting it when better) and records it in r_.second_* unless
// an earlier rival's record says more: ambiguous, then better, worse, rejected, agrees (Weight).
SecondOpinion Registration::Judge(const Refined& other, const Eigen::Isometry3d& start, int inliers,
                                  const char* origin) {
  const double apart = RmsApart(other.target_from_source, best_.target_from_source, fine_);
  SecondOpinion verdict = SecondOpinion::kAgrees;
  if (!other.joined && !other.rejection.empty()) {
    verdict = SecondOpinion::kRejected;
  } else if (!other.joined && apart > r_.used.agreement_mm) {
    verdict = Compare(best_, other);
  }
  // The other: the rival, or the pose it replaced.
  const Refined second = verdict == SecondOpinion::kBetter ? best_ : other;
  if (verdict == SecondOpinion::kBetter) {
    r_.ransac_inliers = inliers;
    r_.initial_target_from_source = start;
    Adopt(other);
    best_ = other;
  }
  if (Weight(verdict) < Weight(r_.second_opinion)) return verdict;
  r_.second_opinion = verdict;
  r_.second_fitness = second.fitness;
  r_.second_inlier_rmse_mm = second.rmse_mm;
  r_.second_distance_mm = apart;
  r_.second_origin = origin;
  r_.second_rejection = verdict == SecondOpinion::kRejected ? other.rejection : "";
  const bool compared = verdict != SecondOpinion::kRejected && verdict != SecondOpinion::kAgrees;
  r_.second_colour_agreement = compared ? second.quality.colour_agreement : -1;
  r_.second_target_from_source = second.target_from_source;
  return verdict;
}

// The best checked mode apart from the accepted pose, if it explains enough of the target.
void Registration::RivalModes() {
  r_.second_opinion = SecondOpinion::kNone;
  std::vector<std::pair<int, size_t>> by_score;  // (-score, mode)
  for (size_t k = 0; k < modes_.size(); ++k) by_score.emplace_back(-CheckScore(modes_[k].h), k);
  std::stable_sort(by_score.begin(), by_score.end());
  const double accepted_score = -ranked_[accepted_].first;
  // Where geometry alone decides (the colours do not agree at the fit), noisy FPFH can leave
  // RANSAC's best start with a pose that fits much of a vault tilted (21 deg off, fitness
  // 0.6-0.75, the right pose 1.0): then up to kGeometryOnlyRivals modes are refined, whatever
  // their check score, and the best verified one is kept.
  const bool geometry_only = best_.quality.colour_agreement < kMinColourAgreement;
  int refined = 0;
  for (const auto& [minus_score, k] : by_score) {
    if (!geometry_only && -minus_score < o_.second_opinion_score * accepted_score) break;
    const Eigen::Isometry3d& start = modes_[k].h;
    const int inliers = modes_[k].inliers;
    if (RmsApart(start, best_.target_from_source, fine_) <=
        r_.used.icp_max_correspondence_mm.front())
      continue;
    Judge(Refine(start, &best_.target_from_source), start, inliers, "RANSAC");
    if (!geometry_only || ++refined == kGeometryOnlyRivals ||
        r_.second_opinion == SecondOpinion::kAmbiguous)
      break;
  }
}

// Half turns: a shape close to symmetric under one (a vault about its dorsal axis, a box, a
// dome on a plate) fits nearly as well turned, and RANSAC may have drawn only the wrong one.
// The accepted pose composed with a half turn of the model about each of its principal axes
// (through its centroid) is checked like a hypothesis, and refined and judged like the second
// opinion when it scores as well.
void Registration::HalfTurns() {
  const char* names[3] = {"half turn about the model's least axis",
                          "half turn about the model's middle axis",
                          "half turn about the model's longest axis"};
  // Not where the colours agree closely at the accepted pose (the skull's classes, paint): it
  // is then no half-turned copy of the right pose, whose colours would disagree, and the three
  // ICPs are saved. A render's shading is symmetric with the shape: a flipped dome on its plate
  // still agrees 0.49 (0.64 the right pose).
  const bool settled_by_colour = best_.quality.colour_agreement >= kSettledColourAgreement;
  // A half turn that fits better replaces the pose, whose own half turns are then tried from
  // the first axis again (a flipped dome on its plate is the half turn about another axis of
  // RANSAC's poor start; the true pose, its twin under the turn about the dome's axis, shows
  // the result ambiguous): up to kHalfTurnRestarts times.
  int restarts = 0;
  // The scan's shifts (one first ICP reach apart), and its misfit's cap.
  HalfTurnScan scan;
  scan.step = r_.used.icp_max_correspondence_mm.front();
  scan.cap2 = static_cast<float>(scan.step * scan.step);
  scan.shifts = static_cast<int>(std::min(0.5 * m_.long_span_mm / scan.step, 64.0));
  scan.stride = kHalfTurnScanThinning * stride_;
  for (int k = 0; k < 3 && !settled_by_colour && r_.second_opinion != SecondOpinion::kAmbiguous;
       ++k) {
    const Eigen::Isometry3d start = HalfTurnStart(k, scan);
    // Refined when it checks at least second_opinion_score as well as the pose.
    if (CheckScore(start) < o_.second_opinion_score * CheckScore(best_.target_from_source))
      continue;
    const Refined other = Refine(start, &best_.target_from_source);
    if (other.joined) continue;  // no rival
    // A half turn that ends well but outside the orientation bounds: the constraint settles
    // the symmetry, and the record says so.
    if (other.out_of_bounds && other.fitness >= o_.min_fitness) Judge(other, start, 0, names[k]);
    if (!other.rejection.empty()) continue;  // no rival
    if (RmsApart(other.target_from_source, best_.target_from_source, fine_) <= r_.used.agreement_mm)
      continue;
    if (Judge(other, start, 0, names[k]) == SecondOpinion::kBetter &&
        restarts++ < kHalfTurnRestarts)
      k = -1;
  }
}

// A part of an elongated shape, turned, can fit best shifted along it (a vault's caudal half on
// its rostral one, a quarter of the skull's length away), and a vault's dorsal axis leans from
// its least principal axis by its slope (9 deg): the turn about the model's axis k is scanned
// over axes tilted up to 16 deg and shifts along the longest axis one ICP reach apart; the start
// of least misfit at that reach is returned.
Eigen::Isometry3d Registration::HalfTurnStart(int k, const HalfTurnScan& scan) const {
  const double step = scan.step;
  Eigen::Isometry3d start = Eigen::Isometry3d::Identity();
  double start_misfit = std::numeric_limits<double>::infinity();
  for (const double ta : kHalfTurnTiltsDeg) {
    for (const double tb : kHalfTurnTiltsDeg) {
      const Eigen::Vector3d axis =
          Eigen::AngleAxisd(ta * geom::kDegToRad, m_.axes.col((k + 1) % 3)) *
          (Eigen::AngleAxisd(tb * geom::kDegToRad, m_.axes.col((k + 2) % 3)) * m_.axes.col(k));
      Eigen::Isometry3d turn = Eigen::Isometry3d::Identity();  // model frame
      turn.linear() = Eigen::AngleAxisd(std::numbers::pi, axis).matrix();
      turn.translation() = m_.centroid - turn.linear() * m_.centroid;
      for (int j = -scan.shifts; j <= scan.shifts; ++j) {
        Eigen::Isometry3d shifted = turn;
        shifted.pretranslate(j * step * m_.axes.col(2));
        const Eigen::Isometry3d h = best_.target_from_source * shifted;
        const double e = Misfit(h, scan.cap2, scan.stride);
        if (e < start_misfit) {
          start = h;
          start_misfit = e;
        }
      }
    }
  }
  return start;
}

// A continuous symmetry (a plane, a sphere): some motion keeps the target on the model, and the
// colours do not pin it. The other pose is the accepted one moved along it by a tenth of the
// target's radius. False: found (the run fails, ambiguous).
bool Registration::ContinuousSymmetry() {
  if (!(o_.second_opinion && r_.second_opinion != SecondOpinion::kAmbiguous &&
        r_.conditioning < kMinConditioning && r_.colour_agreement < kMinColourAgreement))
    return true;
  const FitQuality& q = best_.quality;
  // free_motion: (rotation x radius, translation), mm; scaled so that it moves the points at
  // the radius by about a tenth of it.
  const Eigen::Vector3d w = q.free_motion.head<3>() / std::max(q.radius_mm, 1e-12);
  const Eigen::Vector3d t = q.free_motion.tail<3>();
  const double step =
      0.1 * q.radius_mm / std::max(1e-12, q.free_motion.head<3>().norm() + t.norm());
  Eigen::Isometry3d slide = Eigen::Isometry3d::Identity();  // in the model's frame
  if (w.norm() > 0) slide.linear() = Eigen::AngleAxisd(step * w.norm(), w.normalized()).matrix();
  slide.translation() = q.centroid - slide.linear() * q.centroid + step * t;
  r_.second_target_from_source = (slide * best_.target_from_source.inverse()).inverse();
  r_.second_fitness = best_.fitness;
  r_.second_inlier_rmse_mm = best_.rmse_mm;
  r_.second_colour_agreement = best_.quality.colour_agreement;
  r_.second_distance_mm = RmsApart(r_.second_target_from_source, best_.target_from_source, fine_);
  r_.second_rejection.clear();
  r_.second_origin = "free motion";
  r_.second_opinion = SecondOpinion::kAmbiguous;
  r_.icp_ms = Ms(t1_, std::chrono::steady_clock::now());
  r_.ambiguous = true;
  return Fail(fmt::format(
      "ambiguous: the geometry leaves the pose free (conditioning {:.2g}, below {:.2g}) and the "
      "colours do not fix it (agreement {:.2f}, below {:.2f})",
      r_.conditioning, kMinConditioning, r_.colour_agreement, kMinColourAgreement));
}

}  // namespace twin::pipeline::registration_detail
