// The registration table (validation/bench/register_table.hpp) on a fixed grid: every shape with
// every colour at every scale, `register`'s defaults. No case may end wrong and marked right, no
// symmetric case may end with success, and the determinable cases not reported ambiguous are
// verified. `mscs-twin bench register-table` draws random cases of the same table with other seeds.
#include <gtest/gtest.h>

#include <cstdio>
#include <vector>

#include "validation/bench/register_table.hpp"

namespace twin::validation {
namespace {

constexpr int kPoints = 20000;             // as the benchmark's default
constexpr double kNoiseFraction = 0.001;   // of the size, per axis
constexpr double kMinVerifiedRate = 0.95;  // of the determinable cases not reported ambiguous
const double kSizesMm[] = {5, 500, 5000};

TEST(RegisterTable, NoCaseIsWrongAndMarkedRight) {
  std::vector<TableRow> rows;
  uint64_t seed = 1;
  for (TableShape shape : {TableShape::kSkull, TableShape::kCtSkull, TableShape::kDomePlate,
                           TableShape::kSphere, TableShape::kPlane, TableShape::kBox}) {
    for (TableColour colour : {TableColour::kReal, TableColour::kRandom, TableColour::kNone}) {
      for (double size : kSizesMm) {
        TableCase c;
        c.shape = shape;
        c.colour = colour;
        c.size_mm = size;
        c.noise_fraction = kNoiseFraction;
        c.overlap = seed % 2 == 0 ? 0.7 : 1.0;
        c.seed = seed++;
        rows.push_back(RunTableCase(c, kPoints, {}, {}));
        const TableRow& r = rows.back();
        EXPECT_NE(r.outcome, TableOutcome::kWrong)
            << TableShapeName(shape) << " " << TableColourName(colour) << " " << size
            << " mm: success with " << r.rotation_error_deg << " deg, "
            << r.translation_error_fraction << " of the size";
        EXPECT_NE(r.outcome, TableOutcome::kUnsettled)
            << TableShapeName(shape) << " " << TableColourName(colour) << " " << size
            << " mm: success on a symmetric case";
      }
    }
  }
  std::printf("%s", TableMarkdown(rows).c_str());
  const TableCounts t = CountTable(rows);
  std::printf("%d cases: %d right, %d ambiguous, %d refused, %d wrong, %d unsettled\n", t.cases,
              t.right, t.ambiguous, t.refused, t.wrong, t.unsettled);
  EXPECT_EQ(t.wrong, 0);
  EXPECT_EQ(t.unsettled, 0);
  EXPECT_GE(t.VerifiedRate(), kMinVerifiedRate)
      << t.determinable_right << " of " << t.determinable_not_ambiguous << " verified";
}

// The truth a case carries: the target is the model's shape moved by it (within the noise).
TEST(RegisterTable, TheTargetIsTheModelMovedByTheTruth) {
  TableCase c;
  c.shape = TableShape::kBox;
  c.size_mm = 500;
  c.noise_fraction = 0;
  c.seed = 7;
  const TableClouds a = MakeTableClouds(c, 2000, {});
  const TableClouds b = MakeTableClouds(c, 2000, {});
  ASSERT_EQ(a.target.points_mm.size(), 2000u);
  EXPECT_EQ(a.target.points_mm, b.target.points_mm);  // seeded
  EXPECT_TRUE(a.target_from_source.isApprox(b.target_from_source));
  // The box's faces: each target point, moved back, lies on one (no noise).
  const Eigen::Isometry3d back = a.target_from_source.inverse();
  for (const Eigen::Vector3f& p : a.target.points_mm) {
    const Eigen::Vector3d q = back * p.cast<double>();
    double nearest = 1e300;
    for (const Eigen::Vector3f& m : a.model.points_mm)
      nearest = std::min(nearest, (q - m.cast<double>()).norm());
    EXPECT_LT(nearest, 0.05 * c.size_mm);  // the draws' spacing at 2000 points
  }
}

}  // namespace
}  // namespace twin::validation
