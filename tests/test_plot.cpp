// The gnuplot report figures: files written, data breaks, relative script names, category axes,
// escaping, and the errors when gnuplot is missing or fails. Needs gnuplot on PATH.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>

#include "pipeline/io/errors.hpp"
#include "validation/report/plot.hpp"

namespace twin::validation::report {
namespace {

namespace fs = std::filesystem;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string Read(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

bool Contains(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

// Width and height from the IHDR chunk, or nothing when `path` is not a PNG.
std::optional<std::pair<uint32_t, uint32_t>> PngSize(const fs::path& path) {
  const std::string b = Read(path);
  if (b.size() < 24 || b.compare(0, 8, "\x89PNG\r\n\x1a\n") != 0 || b.compare(12, 4, "IHDR") != 0) {
    return std::nullopt;
  }
  auto be32 = [&](size_t at) {
    uint32_t v = 0;
    for (size_t i = 0; i < 4; ++i) v = v << 8 | static_cast<unsigned char>(b[at + i]);
    return v;
  };
  return std::make_pair(be32(16), be32(20));
}

// Sets PATH for one scope and restores it, so a failing test does not break the ones after it.
class PathGuard {
 public:
  explicit PathGuard(const std::string& value) {
    const char* old = std::getenv("PATH");
    if (old) old_ = old;
    ::setenv("PATH", value.c_str(), 1);
  }
  ~PathGuard() {
    if (old_) {
      ::setenv("PATH", old_->c_str(), 1);
    } else {
      ::unsetenv("PATH");
    }
  }

 private:
  std::optional<std::string> old_;
};

class PlotTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("twin_test_plot_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  // y = x^2 over 0..4 with x = 2 missing, and an unlabelled reference line.
  static LinePlot GapPlot() {
    LinePlot p;
    p.title = "Step height";
    p.x_label = "stage height (mm)";
    p.y_label = "error (mm)";
    p.series.push_back(
        {"measured", {0, 1, 2, 3, 4}, {0, 1, kNaN, 9, 16}, Series::Style::kLinesPoints});
    p.series.push_back({"", {0, 4}, {0, 16}, Series::Style::kLines});
    return p;
  }

  fs::path dir_;
};

TEST_F(PlotTest, LinePlotWithGapWritesPngOfTheTerminalSize) {
  WriteLinePlot(dir_ / "step_height.png", GapPlot());
  const auto size = PngSize(dir_ / "step_height.png");
  ASSERT_TRUE(size.has_value()) << "not a PNG";
  EXPECT_EQ(size->first, 960u);
  EXPECT_EQ(size->second, 640u);
  // Exactly the three files: no temporary PNG or half-written file is left behind.
  int files = 0;
  for (const auto& e : fs::directory_iterator(dir_)) {
    ++files;
    const std::string ext = e.path().extension().string();
    EXPECT_TRUE(ext == ".png" || ext == ".dat" || ext == ".gp") << e.path();
  }
  EXPECT_EQ(files, 3);
}

TEST_F(PlotTest, DataFileBreaksTheLineWithOneBlankLinePerGap) {
  LinePlot p = GapPlot();
  // Leading, repeated and trailing non-finite values: still one blank line per gap, never two
  // (two would end the index block).
  p.series.push_back({"ragged",
                      {kNaN, 0, 1, 2, 3, 4, 5},
                      {1, 0.123456789, kNaN, INFINITY, 2, 3, kNaN},
                      Series::Style::kLines});
  WriteLinePlot(dir_ / "gap.png", p);
  const std::string dat = Read(dir_ / "gap.dat");
  EXPECT_TRUE(Contains(dat,
                       "# index 0: measured\n"
                       "0 0\n1 1\n"
                       "\n"
                       "3 9\n4 16\n"
                       "\n\n"
                       "# index 1: (no legend entry)\n"
                       "0 0\n4 16\n"
                       "\n\n"
                       "# index 2: ragged\n"
                       "0 0.123456789\n"
                       "\n"
                       "3 2\n4 3\n"))
      << dat;
  EXPECT_TRUE(dat.ends_with("3 2\n4 3\n")) << "a trailing break:\n" << dat;
}

TEST_F(PlotTest, ScriptReadsTheDataByRelativeNameAndWritesThePng) {
  WriteLinePlot(dir_ / "step_height.png", GapPlot());
  const std::string gp = Read(dir_ / "step_height.gp");
  EXPECT_TRUE(Contains(gp, "data = 'step_height.dat'\n")) << gp;
  EXPECT_TRUE(Contains(gp, "if (!exists('out')) out = 'step_height.png'\n")) << gp;
  EXPECT_TRUE(Contains(gp, "set output out\n")) << gp;
  EXPECT_TRUE(Contains(gp, "data index 0 using 1:2 with linespoints lt 1 title 'measured'")) << gp;
  EXPECT_TRUE(Contains(gp, "data index 1 using 1:2 with lines lt 2 notitle")) << gp;
  EXPECT_TRUE(Contains(gp, "set xlabel 'stage height (mm)'\n")) << gp;
  EXPECT_TRUE(Contains(gp, "set ylabel 'error (mm)'\n")) << gp;
  EXPECT_FALSE(Contains(gp, dir_.string())) << "the script must not name its folder";
}

TEST_F(PlotTest, RerunningTheCopiedScriptReproducesThePng) {
  WriteLinePlot(dir_ / "step_height.png", GapPlot());
  const fs::path copy = dir_ / "copy";
  fs::create_directories(copy);
  fs::copy_file(dir_ / "step_height.gp", copy / "step_height.gp");
  fs::copy_file(dir_ / "step_height.dat", copy / "step_height.dat");
  const std::string cmd = "cd '" + copy.string() + "' && gnuplot step_height.gp 2>/dev/null";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  const auto size = PngSize(copy / "step_height.png");
  ASSERT_TRUE(size.has_value());
  EXPECT_EQ(size->first, 960u);
  EXPECT_EQ(size->second, 640u);
}

TEST_F(PlotTest, EmptySeriesKeepsTheBlockIndicesAndItsLegendEntry) {
  LinePlot p = GapPlot();
  p.series.insert(p.series.begin(), Series{"no fit", {}, {}, Series::Style::kLines});
  WriteLinePlot(dir_ / "empty.png", p);
  const std::string dat = Read(dir_ / "empty.dat");
  EXPECT_TRUE(Contains(dat, "# index 0: no fit\nNaN NaN\n\n\n# index 1: measured\n")) << dat;
  const std::string gp = Read(dir_ / "empty.gp");
  EXPECT_TRUE(Contains(gp, "NaN with lines lt 1 title 'no fit'")) << gp;
  EXPECT_TRUE(Contains(gp, "data index 1 using 1:2 with linespoints lt 2 title 'measured'")) << gp;
  EXPECT_TRUE(PngSize(dir_ / "empty.png").has_value());
}

TEST_F(PlotTest, NoFiniteDataStillDrawsAFigureSayingSo) {
  LinePlot p;
  p.title = "nothing";
  p.x_label = "x (mm)";
  p.y_label = "y (mm)";
  p.series.push_back({"all NaN", {1, 2}, {kNaN, kNaN}, Series::Style::kPoints});
  WriteLinePlot(dir_ / "none.png", p);
  EXPECT_TRUE(Contains(Read(dir_ / "none.gp"), "set label 'no data'"));
  EXPECT_TRUE(PngSize(dir_ / "none.png").has_value());
}

TEST_F(PlotTest, BoxPlotPutsCategoryNamesAtIntegerPositions) {
  BoxPlot p;
  p.title = "Translational error";
  p.x_label = "method";
  p.y_label = "e_t (mm)";
  p.groups = {{"R", {5, 1, 4, 2, 3}}, {"R+Cs", {}}, {"R+Cs+Co", {1, 2, 3, 4, 100, kNaN}}};
  WriteBoxPlot(dir_ / "box.png", p);
  const std::string gp = Read(dir_ / "box.gp");
  EXPECT_TRUE(Contains(gp, "set xtics ('R' 1, 'R+Cs' 2, 'R+Cs+Co' 3) nomirror\n")) << gp;
  EXPECT_TRUE(Contains(gp, "set xrange [0.5:3.5]\n")) << gp;
  EXPECT_TRUE(Contains(gp, "unset mxtics\n")) << gp;
  EXPECT_TRUE(Contains(gp, "set label 'no data' at first 2, graph 0.5 center\n")) << gp;
  EXPECT_TRUE(Contains(gp, "set xlabel 'method'\n")) << gp;
  const std::string dat = Read(dir_ / "box.dat");
  // Quartiles 2, 3, 4 of 1..5; the 100 lies beyond q3 + 1.5 IQR = 7, so the whisker stops at 4.
  EXPECT_TRUE(Contains(dat, "1 1 2 3 4 5 5 \"R\"\n")) << dat;
  EXPECT_TRUE(Contains(dat, "2 NaN NaN NaN NaN NaN 0 \"R+Cs\"\n")) << dat;
  EXPECT_TRUE(Contains(dat, "3 1 2 3 4 4 5 \"R+Cs+Co\"\n")) << dat;
  EXPECT_TRUE(
      Contains(dat, "# index 1: outliers (beyond 1.5 IQR of the box): position value\n3 100\n"))
      << dat;
  const auto size = PngSize(dir_ / "box.png");
  ASSERT_TRUE(size.has_value());
  EXPECT_EQ(size->first, 960u);
}

TEST_F(PlotTest, LabelsWithUnderscoresQuotesAndBackquotesAreLiteral) {
  EXPECT_EQ(GnuplotQuote("e_t 'x' \"y\" a\\b `c`\nd"), "'e_t ''x'' \"y\" a\\b `c` d'");
  LinePlot p = GapPlot();
  // A backquoted command would run in a double-quoted gnuplot string; here it must not.
  const fs::path marker = dir_ / "ran";
  p.title = "e_t of 'R+Cs' \"quoted\" C:\\dir `touch " + marker.string() + "`";
  p.x_label = "stage_height (mm)";
  p.series[0].label = "fit_1 'a'";
  WriteLinePlot(dir_ / "escape.png", p);
  const std::string gp = Read(dir_ / "escape.gp");
  EXPECT_TRUE(Contains(
      gp, "set title 'e_t of ''R+Cs'' \"quoted\" C:\\dir `touch " + marker.string() + "`'\n"))
      << gp;
  EXPECT_TRUE(Contains(gp, "set xlabel 'stage_height (mm)'\n")) << gp;
  EXPECT_TRUE(Contains(gp, "title 'fit_1 ''a'''")) << gp;
  // Underscores as underscores, not subscripts, on both terminals.
  EXPECT_TRUE(Contains(gp, "set terminal pngcairo size 960,640 noenhanced")) << gp;
  EXPECT_TRUE(Contains(gp, "set terminal png size 960,640 noenhanced")) << gp;
  EXPECT_TRUE(PngSize(dir_ / "escape.png").has_value());
  EXPECT_FALSE(fs::exists(marker)) << "a backquoted command in a label ran";
}

TEST_F(PlotTest, MissingGnuplotIsAnInputErrorBeforeAnyFileIsWritten) {
  const fs::path empty = dir_ / "empty_bin";
  fs::create_directories(empty);
  PathGuard path(empty.string());
  try {
    WriteLinePlot(dir_ / "p.png", GapPlot());
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_STREQ(e.what(),
                 "gnuplot not found on PATH: install Debian's gnuplot-nox (ci/install-deps does)");
  }
  BoxPlot b{"t", "method", "e_t (mm)", {{"R", {1}}}};
  EXPECT_THROW(WriteBoxPlot(dir_ / "b.png", b), InputError);
  EXPECT_FALSE(fs::exists(dir_ / "p.dat"));
  EXPECT_FALSE(fs::exists(dir_ / "p.gp"));
}

// A stand-in gnuplot on PATH that runs `body` (a shell script).
void FakeGnuplot(const fs::path& bin, const std::string& body) {
  fs::create_directories(bin);
  std::ofstream(bin / "gnuplot") << "#!/bin/sh\n" << body << "\n";
  fs::permissions(bin / "gnuplot", fs::perms::owner_all);
}

TEST_F(PlotTest, GnuplotFailureNamesTheScript) {
  FakeGnuplot(dir_ / "bin", "echo 'line 3: undefined variable' >&2; exit 3");
  PathGuard path((dir_ / "bin").string());
  try {
    WriteLinePlot(dir_ / "fail.png", GapPlot());
    FAIL() << "no error";
  } catch (const InputError& e) {
    FAIL() << "a gnuplot failure is not bad input: " << e.what();
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_TRUE(Contains(what, (dir_ / "fail.gp").string())) << what;
    EXPECT_TRUE(Contains(what, "exit status 3")) << what;
    EXPECT_TRUE(Contains(what, "undefined variable")) << what;
  }
  EXPECT_FALSE(fs::exists(dir_ / "fail.png"));
}

TEST_F(PlotTest, GnuplotWritingNoPngIsAnError) {
  FakeGnuplot(dir_ / "bin", "exit 0");
  PathGuard path((dir_ / "bin").string());
  try {
    WriteLinePlot(dir_ / "nopng.png", GapPlot());
    FAIL() << "no error";
  } catch (const std::runtime_error& e) {
    EXPECT_TRUE(Contains(e.what(), "nopng.gp")) << e.what();
    EXPECT_TRUE(Contains(e.what(), "no PNG")) << e.what();
  }
}

TEST_F(PlotTest, BadSeriesAndMissingAxisLabelsAreRejected) {
  LinePlot p = GapPlot();
  p.series[1].y.pop_back();
  EXPECT_THROW(WriteLinePlot(dir_ / "bad.png", p), std::invalid_argument);
  LinePlot q = GapPlot();
  q.y_label.clear();
  EXPECT_THROW(WriteLinePlot(dir_ / "bad.png", q), std::invalid_argument);
  EXPECT_THROW(WriteBoxPlot(dir_ / "bad.png", BoxPlot{"t", "", "e_t (mm)", {}}),
               std::invalid_argument);
}

}  // namespace
}  // namespace twin::validation::report
