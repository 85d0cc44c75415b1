// Internal to registration: what the prepared model (prepared_model.cpp) and a run that uses it
// (register.cpp, second_opinion.cpp) share. Units: mm.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <chrono>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "pipeline/io/ply.hpp"
#include "pipeline/registration/descriptors.hpp"
#include "pipeline/registration/icp.hpp"
#include "pipeline/registration/register.hpp"

namespace twin::pipeline {

struct PreparedModel::Impl {
  ModelOptions given;    // as given to the constructor
  ModelOptions options;  // derived lengths filled in
  double extent_mm = 0, spacing_mm = 0;
  bool labels = false;    // the model carries labels
  io::ColoredCloud thin;  // RANSAC grid
  // Label context per class, and FPFH, class-blind; null: not prepared.
  std::unique_ptr<registration_detail::DescriptorSet> context, fpfh;
  std::unique_ptr<IcpTarget> icp;
  // The model's centroid and principal axes (columns, by ascending variance): the half turns
  // about them are the symmetries a shape close to symmetric comes near.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();
  double long_span_mm = 0;  // the extent of the thinned cloud along its longest axis
};

namespace registration_detail {

// Throws InputError where the point, colour and label counts differ or a point is not finite;
// `what` names the cloud in the message.
void CheckFinite(const io::ColoredCloud& c, const char* what);

inline double Ms(std::chrono::steady_clock::time_point a, std::chrono::steady_clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

// RMS distance between where two poses put the target's points (strided, up to 1000), mm.
double RmsApart(const Eigen::Isometry3d& a_target_from_source,
                const Eigen::Isometry3d& b_target_from_source, const io::ColoredCloud& target);

// Two verified poses of comparable fitness: the colours pick one when they agree with it by at
// least this much more (FitQuality::colour_agreement) and with one of them by at least
// kMinColourAgreement.
inline constexpr double kColourAgreementMargin = 0.1;
inline constexpr double kMinColourAgreement = 0.3;

// One Register run: its shared state, and its stages in the order Run calls them (register.cpp;
// the second opinion's in second_opinion.cpp). A stage that ends the run returns false, the
// result's reason filled in (Fail).
class Registration {
 public:
  Registration(const PreparedModel::Impl& m, const io::ColoredCloud& target,
               const RegistrationOptions& o, std::chrono::steady_clock::time_point t0)
      : m_(m), mo_(m.options), o_(o), target_(target), t0_(t0) {}
  Registration(const Registration&) = delete;
  Registration& operator=(const Registration&) = delete;

  RegistrationResult Run();

 private:
  // For the second opinion: as many distinct hypotheses (modes), the best of each cluster, where
  // hypotheses that put a few probe points of the target within the first ICP reach (RMS) of
  // each other share a cluster. Kept apart from the shortlist, which they do not change.
  struct Mode {
    int inliers;
    Eigen::Isometry3d h;
    std::vector<Eigen::Vector3d> probes;  // the probe points in the model frame
  };
  struct Draw {
    std::array<size_t, 3> ids;
    Eigen::Isometry3d h;
    int inliers = -1;  // -1: not a hypothesis (non-finite, or out of the orientation bounds)
  };
  struct Refined {
    Eigen::Isometry3d target_from_source = Eigen::Isometry3d::Identity();
    double fitness = 0, rmse_mm = 0;
    std::string rejection;  // empty: it passed every gate
    double roi_fitness = -1;
    size_t roi_points = 0;
    bool roi_wide = false;
    bool joined = false;     // it came within agreement_mm of `near` after a stage (and stopped)
    FitQuality quality;      // at the last reach, where it passed the gates
    bool geometric = false;  // its last reach ran again without colour (they did not agree)
    bool out_of_bounds = false;  // rejected for the orientation constraint alone
  };

  bool Fail(std::string why);
  // Checks and set-up.
  void DeriveSettings();
  bool ThinTarget();
  // Correspondences in descriptor space.
  bool Correspond();
  // RANSAC: the draws and their prerejection, the shortlist and the modes.
  bool Ransac();
  std::vector<Draw> Draws() const;
  void AddMode(int inliers, const Eigen::Isometry3d& h);
  // Hypothesis scoring.
  template <class Visit>
  void Probe(const Eigen::Isometry3d& h, size_t every, Visit&& visit) const;
  int CheckScore(const Eigen::Isometry3d& h) const;
  double Misfit(const Eigen::Isometry3d& h, float cap2, size_t every) const;
  void Rank();
  // Colored ICP of the checked starts.
  bool RefineStarts();
  Refined Refine(const Eigen::Isometry3d& start, const Eigen::Isometry3d* near);
  IcpResult Approach(const Eigen::Isometry3d& start, const Eigen::Isometry3d& near, bool* joined);
  void RefineRegion(Eigen::Isometry3d* model_from_target, Refined* out);
  void Gate(const Eigen::Isometry3d& start, const IcpResult& icp,
            const std::optional<FitQuality>& quality, Refined* out) const;
  void Adopt(const Refined& x);
  // The rivals (second_opinion.cpp): the second opinion's modes and the half turns.
  SecondOpinion Compare(const Refined& a, const Refined& other) const;
  SecondOpinion Judge(const Refined& other, const Eigen::Isometry3d& start, int inliers,
                      const char* origin);
  void RivalModes();
  void HalfTurns();
  struct HalfTurnScan {
    double step = 0;    // the shifts' spacing: the first ICP reach (mm)
    float cap2 = 0;     // the misfit's cap, squared (mm^2)
    int shifts = 0;     // shifts each way along the longest axis
    size_t stride = 1;  // every stride-th target point
  };
  Eigen::Isometry3d HalfTurnStart(int k, const HalfTurnScan& scan) const;
  // The continuous-symmetry check.
  bool ContinuousSymmetry();
  // The result.
  void Finish();

  const PreparedModel::Impl& m_;
  const ModelOptions& mo_;  // the model's own, never o_.model
  const RegistrationOptions& o_;
  const io::ColoredCloud& target_;
  const std::chrono::steady_clock::time_point t0_;
  std::chrono::steady_clock::time_point t1_;  // RANSAC done
  RegistrationResult r_;
  bool target_labels_ = false;
  io::ColoredCloud thin_;  // the target on the RANSAC grid
  bool same_class_ = false;
  const DescriptorSet* set_ = nullptr;
  std::vector<Eigen::Vector3d> cs_, ct_;                      // model and target ends
  std::vector<std::pair<int, Eigen::Isometry3d>> shortlist_;  // (inliers, hypothesis)
  std::vector<Mode> modes_;                                   // best first
  std::vector<Eigen::Vector3d> probes_;         // target points that tell the modes apart
  double cluster2_ = 0;                         // squared distance within which probes share a mode
  std::vector<Eigen::Vector3d> q_;              // scratch: no allocation per hypothesis
  size_t stride_ = 1;                           // the check's target points: every stride_-th
  float reach2_ = 0;                            // the verification reach, squared
  std::vector<std::pair<int, size_t>> ranked_;  // (-score, shortlist index)
  io::ColoredCloud fine_;                       // the target on the ICP grid
  IcpOptions icp_options_;
  size_t accepted_ = 0;  // index into ranked_
  Refined best_;
};

}  // namespace registration_detail
}  // namespace twin::pipeline
