#include "validation/view/viewer.hpp"

#include <vtkActor.h>
#include <vtkCallbackCommand.h>
#include <vtkCamera.h>
#include <vtkCellArray.h>
#include <vtkDataArray.h>
#include <vtkIdTypeArray.h>
#include <vtkImageData.h>
#include <vtkInteractorStyleTrackballCamera.h>
#include <vtkLightKit.h>
#include <vtkLogger.h>
#include <vtkMatrix4x4.h>
#include <vtkNew.h>
#include <vtkObjectFactory.h>
#include <vtkOutputWindow.h>
#include <vtkPCANormalEstimation.h>
#include <vtkPointData.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkPolyDataMapper.h>
#include <vtkProperty.h>
#include <vtkRenderWindow.h>
#include <vtkRenderWindowInteractor.h>
#include <vtkRenderer.h>
#include <vtkSmartPointer.h>
#include <vtkTextActor.h>
#include <vtkTextProperty.h>
#include <vtkUnsignedCharArray.h>
#include <vtkWindowToImageFilter.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <numbers>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/images.hpp"

namespace twin::validation::view {
namespace {

// VTK's own messages would print several lines with timestamps: its errors are collected and
// thrown as one line, its warnings dropped.
class CollectingOutput : public vtkOutputWindow {
 public:
  static CollectingOutput* New();
  void DisplayText(const char* text) override {
    if (GetCurrentMessageType() == MESSAGE_TYPE_ERROR && first_error.empty())
      first_error = text ? text : "unknown VTK error";
  }
  std::string first_error;
};
CollectingOutput* CollectingOutput::New() { VTK_STANDARD_NEW_BODY(CollectingOutput); }

// Installs the collector for one render and restores VTK's window after it.
class VtkMessages {
 public:
  VtkMessages() {
    previous_ = vtkOutputWindow::GetInstance();
    vtkOutputWindow::SetInstance(collector_);
    vtkLogger::SetStderrVerbosity(vtkLogger::VERBOSITY_OFF);
  }
  ~VtkMessages() { vtkOutputWindow::SetInstance(previous_); }
  // Throws the first VTK error since construction, on one line.
  void ThrowIfError(const std::string& what) const {
    std::string e = collector_->first_error;
    if (e.empty()) return;
    std::replace(e.begin(), e.end(), '\n', ' ');
    while (!e.empty() && e.back() == ' ') e.pop_back();
    throw std::runtime_error(fmt::format("{}: VTK: {}", what, e));
  }

 private:
  vtkNew<CollectingOutput> collector_;
  vtkSmartPointer<vtkOutputWindow> previous_;
};

// Dark grey, so that the white model and every label colour stand out (the paper's figure draws
// its clouds on a dark background).
constexpr double kBackground[3] = {0.11, 0.12, 0.14};

vtkSmartPointer<vtkMatrix4x4> ToVtk(const Eigen::Isometry3d& t) {
  auto m = vtkSmartPointer<vtkMatrix4x4>::New();
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) m->SetElement(r, c, t.matrix()(r, c));
  }
  return m;
}

Eigen::Vector3d FromVtk(const double* p) { return {p[0], p[1], p[2]}; }

// The 2nd and 98th percentiles of each coordinate: outliers (SGBM mismatches) do not stretch
// the fitted views.
struct RobustBox {
  Eigen::Vector3d lo = Eigen::Vector3d::Zero(), hi = Eigen::Vector3d::Zero();
  bool empty = true;
};
RobustBox BoxOf(const io::ColoredCloud& c, const Eigen::Isometry3d& view_from_cloud) {
  RobustBox b;
  const size_t n = c.points_mm.size();
  if (n == 0) return b;
  std::vector<double> v(n);
  for (int k = 0; k < 3; ++k) {
    for (size_t i = 0; i < n; ++i) v[i] = (view_from_cloud * c.points_mm[i].cast<double>())[k];
    const size_t lo = n / 50, hi = n - 1 - n / 50;
    std::nth_element(v.begin(), v.begin() + lo, v.end());
    b.lo[k] = v[lo];
    std::nth_element(v.begin(), v.begin() + hi, v.end());
    b.hi[k] = v[hi];
  }
  b.empty = false;
  return b;
}

// The typical distance between neighbouring points of a surface cloud (mm): the area of its box
// over the two largest extents, per point.
double PointSpacing(const io::ColoredCloud& c) {
  const RobustBox b = BoxOf(c, Eigen::Isometry3d::Identity());
  if (b.empty) return 0;
  Eigen::Vector3d e = (b.hi - b.lo).cwiseMax(1e-9);
  std::sort(e.data(), e.data() + 3);
  return std::sqrt(e[1] * e[2] / static_cast<double>(c.points_mm.size()));
}

struct LayerActor {
  const Layer* layer = nullptr;
  vtkSmartPointer<vtkPolyData> data;
  vtkSmartPointer<vtkActor> actor;
  double spacing_mm = 0;
  RobustBox box;  // view frame
};

vtkSmartPointer<vtkPolyData> PolyDataOf(const io::ColoredCloud& c, bool colours) {
  const auto n = static_cast<vtkIdType>(c.points_mm.size());
  vtkNew<vtkPoints> points;
  points->SetDataTypeToFloat();
  points->SetNumberOfPoints(n);
  vtkNew<vtkIdTypeArray> offsets, connectivity;
  offsets->SetNumberOfValues(n + 1);
  connectivity->SetNumberOfValues(n);
  for (vtkIdType i = 0; i < n; ++i) {
    const Eigen::Vector3f& p = c.points_mm[i];
    points->SetPoint(i, p.x(), p.y(), p.z());
    offsets->SetValue(i, i);
    connectivity->SetValue(i, i);
  }
  offsets->SetValue(n, n);
  vtkNew<vtkCellArray> verts;
  verts->SetData(offsets, connectivity);
  auto pd = vtkSmartPointer<vtkPolyData>::New();
  pd->SetPoints(points);
  pd->SetVerts(verts);
  if (colours && c.rgb.size() == c.points_mm.size()) {
    vtkNew<vtkUnsignedCharArray> rgb;
    rgb->SetName("rgb");
    rgb->SetNumberOfComponents(3);
    rgb->SetNumberOfTuples(n);
    for (vtkIdType i = 0; i < n; ++i) {
      for (int k = 0; k < 3; ++k) rgb->SetValue(3 * i + k, c.rgb[i][k]);
    }
    pd->GetPointData()->SetScalars(rgb);
  }
  return pd;
}

// Everything drawn: one actor per layer, the legend, and the camera presets.
class Scene {
 public:
  Scene(const ViewScene& s, const RenderOptions& o) : s_(s), o_(o) {
    renderer_->SetBackground(kBackground[0], kBackground[1], kBackground[2]);
    // A key light above and to the side of the camera, with fill and back lights, so that the
    // shaded models show their relief even when seen head on (the clouds are unlit).
    vtkNew<vtkLightKit> lights;
    for (auto set : {&vtkLightKit::SetKeyLightWarmth, &vtkLightKit::SetFillLightWarmth,
                     &vtkLightKit::SetBackLightWarmth, &vtkLightKit::SetHeadLightWarmth})
      (lights.Get()->*set)(0.5);  // neutral: the estimate is white, as in the paper's figure
    lights->AddLightsToRenderer(renderer_);
    for (const Layer& l : s.layers) {
      LayerActor a;
      a.layer = &l;
      a.data = PolyDataOf(l.cloud, !l.colour);
      vtkNew<vtkPolyDataMapper> mapper;
      mapper->SetInputData(a.data);
      a.actor = vtkSmartPointer<vtkActor>::New();
      a.actor->SetMapper(mapper);
      a.actor->SetUserMatrix(ToVtk(l.view_from_cloud));
      vtkProperty* p = a.actor->GetProperty();
      if (l.colour) {
        // The posed models are shaded (normals from their points, see OrientNormals) so that
        // the vault's shape reads; the clouds keep the colours they were seen in.
        mapper->ScalarVisibilityOff();
        p->SetColor((*l.colour)[0], (*l.colour)[1], (*l.colour)[2]);
        p->SetAmbient(0.35);
        p->SetDiffuse(0.7);
        p->SetSpecular(0.05);
        p->SetSpecularPower(10);
      } else {
        mapper->SetColorModeToDirectScalars();
        mapper->SetScalarModeToUsePointData();
        p->LightingOff();
      }
      a.actor->SetVisibility(o.shown[static_cast<int>(l.kind)]);
      a.spacing_mm = PointSpacing(l.cloud);
      a.box = BoxOf(l.cloud, l.view_from_cloud);
      renderer_->AddActor(a.actor);
      actors_.push_back(a);
    }
    legend_->GetTextProperty()->SetFontSize(15);
    legend_->GetTextProperty()->SetColor(0.92, 0.92, 0.92);
    legend_->GetTextProperty()->SetFontFamilyToCourier();
    legend_->GetTextProperty()->SetLineSpacing(1.25);
    legend_->SetPosition(10, 10);
    renderer_->AddViewProp(legend_);
    legend_->SetVisibility(false);
  }

  vtkRenderer* renderer() { return renderer_; }
  void SetLegend(bool on, bool with_keys) {
    legend_on_ = on;
    legend_keys_ = with_keys;
    UpdateLegend();
  }
  bool legend() const { return legend_on_; }

  // Toggles the layer behind key 1..4; false when the folder has no such layer.
  bool Toggle(LayerKind k) {
    for (LayerActor& a : actors_) {
      if (a.layer->kind != k) continue;
      a.actor->SetVisibility(!a.actor->GetVisibility());
      UpdateLegend();
      return true;
    }
    return false;
  }

  std::vector<std::string> Cameras() const {
    std::vector<std::string> c;
    for (const std::string& n : CameraNames()) {
      if (n != "left" || s_.left) c.push_back(n);
    }
    return c;
  }

  // Puts the camera at a preset for an image of width x height.
  void PlaceCamera(const std::string& name, int width, int height) {
    camera_ = name;
    vtkCamera* cam = renderer_->GetActiveCamera();
    RobustBox box;
    for (const LayerActor& a : actors_) {
      if (!a.actor->GetVisibility() || a.box.empty) continue;
      box.lo = box.empty ? a.box.lo : box.lo.cwiseMin(a.box.lo);
      box.hi = box.empty ? a.box.hi : box.hi.cwiseMax(a.box.hi);
      box.empty = false;
    }
    if (box.empty) {  // nothing shown: fit every layer
      for (const LayerActor& a : actors_) {
        if (a.box.empty) continue;
        box.lo = box.empty ? a.box.lo : box.lo.cwiseMin(a.box.lo);
        box.hi = box.empty ? a.box.hi : box.hi.cwiseMax(a.box.hi);
        box.empty = false;
      }
    }
    const Eigen::Vector3d centre =
        box.empty ? Eigen::Vector3d::Zero().eval() : Eigen::Vector3d(0.5 * (box.lo + box.hi));
    if (name == "left") {
      const VtkCameraSetup v = ToVtkCamera(s_.left->Resized(width, height));
      const Eigen::Vector3d axis = (v.focal_point - v.position).normalized();
      // VTK turns and zooms about the focal point: put it at the shown layers' depth.
      const double depth = std::max((centre - v.position).dot(axis), 1.0);
      const Eigen::Vector3d focal = v.position + depth * axis;
      cam->SetPosition(v.position.data());
      cam->SetFocalPoint(focal.data());
      cam->SetViewUp(v.view_up.data());
      cam->SetViewAngle(v.view_angle_deg);
      cam->SetWindowCenter(v.window_center.x(), v.window_center.y());
    } else {
      // Directions of view and the screen's up, in the view frame (y down, z away from the
      // cameras): the image seen from the cameras, tilted, or from the side.
      const double t = 40 * std::numbers::pi / 180;
      Eigen::Vector3d dir(0, 0, 1), up(0, -1, 0);
      if (name == "oblique") {
        dir = Eigen::Vector3d(0, -std::sin(t), std::cos(t));
        up = Eigen::Vector3d(0, -std::cos(t), -std::sin(t));
      } else if (name == "side") {
        dir = Eigen::Vector3d(1, 0, 0);
        up = Eigen::Vector3d(0, 0, -1);
      }
      // The nearest distance from the box centre at which every corner of the box is inside
      // the view with a 6% margin (VTK's ResetCamera fits the bounding sphere: loose for a
      // flat cloud).
      const double angle_deg = 30;
      const double tan_v = 0.94 * std::tan(0.5 * angle_deg * std::numbers::pi / 180);
      const double tan_h = tan_v * width / height;
      const Eigen::Vector3d right = dir.cross(up).normalized();  // screen x
      double dist = 1;
      for (int corner = 0; corner < 8 && !box.empty; ++corner) {
        const Eigen::Vector3d p(corner & 1 ? box.hi.x() : box.lo.x(),
                                corner & 2 ? box.hi.y() : box.lo.y(),
                                corner & 4 ? box.hi.z() : box.lo.z());
        const Eigen::Vector3d q = p - centre;
        const double along = q.dot(dir);  // towards the far side
        dist = std::max(
            {dist, std::abs(q.dot(up)) / tan_v - along, std::abs(q.dot(right)) / tan_h - along});
      }
      const Eigen::Vector3d from = centre - dist * dir;
      cam->SetWindowCenter(0, 0);
      cam->SetViewAngle(angle_deg);
      cam->SetFocalPoint(centre.data());
      cam->SetPosition(from.data());
      cam->SetViewUp(up.data());
    }
    renderer_->ResetCameraClippingRange();
    OrientNormals();
    UpdateForCamera(height);
    UpdateLegend();
  }
  const std::string& camera() const { return camera_; }

  // What follows the camera: point sizes that close the gaps between neighbours at the current
  // zoom, and a depth bias. A good estimate, the truth and the RGB cloud's skull lie within a
  // tenth of a millimetre of each other, where their points would interleave in stripes; the
  // truth and the RGB cloud (the context) are drawn two of their point spacings further along
  // the line of sight (about 0.1 and 0.15 mm, a fraction of a pixel sideways), so the white
  // model wins there, and the yellow shows only where the estimate and the truth really part.
  void UpdateForCamera(int height) {
    vtkCamera* cam = renderer_->GetActiveCamera();
    const double f_px = 0.5 * height / std::tan(0.5 * cam->GetViewAngle() * std::numbers::pi / 180);
    const Eigen::Vector3d eye = FromVtk(cam->GetPosition());
    for (LayerActor& a : actors_) {
      const Eigen::Vector3d c = a.box.empty ? eye : Eigen::Vector3d(0.5 * (a.box.lo + a.box.hi));
      double size = o_.point_size_px;
      if (size <= 0) {
        const double dist = std::max((c - eye).norm(), 1e-6);
        size = std::ceil(1.5 * a.spacing_mm * f_px / dist);
      }
      a.actor->GetProperty()->SetPointSize(std::clamp(size * scale_, 1.0, 12.0));
      const bool behind = a.layer->kind == LayerKind::kTruth || a.layer->kind == LayerKind::kRgb;
      if (behind && (c - eye).norm() > 0) {
        Eigen::Isometry3d biased = Eigen::Isometry3d::Identity();
        biased.translation() = 2 * a.spacing_mm * (c - eye).normalized();
        a.actor->SetUserMatrix(ToVtk(biased * a.layer->view_from_cloud));
      }
    }
  }
  void ScalePoints(double factor, int height) {
    scale_ = std::clamp(scale_ * factor, 0.25, 8.0);
    UpdateForCamera(height);
  }

 private:
  // Normals of the posed models from their points (PCA over 12 neighbours), turned towards the
  // camera: the headlight then shades the surface.
  void OrientNormals() {
    const Eigen::Vector3d eye = FromVtk(renderer_->GetActiveCamera()->GetPosition());
    for (LayerActor& a : actors_) {
      if (!a.layer->colour || a.data->GetNumberOfPoints() < 12) continue;
      const Eigen::Vector3d eye_in_cloud = a.layer->view_from_cloud.inverse() * eye;
      vtkNew<vtkPCANormalEstimation> normals;
      normals->SetInputData(a.data);
      normals->SetSampleSize(12);
      normals->SetNormalOrientationToPoint();
      normals->SetOrientationPoint(eye_in_cloud.x(), eye_in_cloud.y(), eye_in_cloud.z());
      normals->Update();
      if (vtkDataArray* n = normals->GetOutput()->GetPointData()->GetNormals())
        a.data->GetPointData()->SetNormals(n);
    }
  }

  void UpdateLegend() {
    if (!legend_on_) {
      legend_->SetVisibility(false);
      return;
    }
    std::string text;
    for (int k = kLayerKinds - 1; k >= 0; --k) {  // drawn from the bottom up
      for (const LayerActor& a : actors_) {
        if (static_cast<int>(a.layer->kind) != k) continue;
        const std::string line =
            legend_keys_
                ? fmt::format("{} [{}] {} ({} points)", k + 1, a.actor->GetVisibility() ? "x" : " ",
                              Title(*a.layer), a.layer->cloud.points_mm.size())
                : fmt::format("{}", Title(*a.layer));
        if (!legend_keys_ && !a.actor->GetVisibility()) continue;
        text = line + (text.empty() ? "" : "\n") + text;
      }
    }
    if (legend_keys_) text += fmt::format("\ncamera: {} (v: next)", camera_);
    legend_->SetInput(text.c_str());
    legend_->SetVisibility(true);
  }

  const ViewScene& s_;
  const RenderOptions& o_;
  vtkNew<vtkRenderer> renderer_;
  vtkNew<vtkTextActor> legend_;
  std::vector<LayerActor> actors_;
  std::string camera_;
  bool legend_on_ = false, legend_keys_ = false;
  double scale_ = 1;
};

std::pair<int, int> SizeOf(const ViewScene& s, const RenderOptions& o) {
  if (o.width > 0 && o.height > 0) return {o.width, o.height};
  if (s.left) return {s.left->width, s.left->height};
  return {960, 540};
}

std::string StartCamera(const ViewScene& s, const RenderOptions& o) {
  if (!o.camera.empty()) return o.camera;
  return s.left ? "left" : "top";
}

// Keys 1..4 and the viewer's own; everything else goes to VTK's trackball camera (q quits).
class KeyStyle : public vtkInteractorStyleTrackballCamera {
 public:
  static KeyStyle* New();
  std::function<bool(char)> on_key;
  void OnChar() override {
    if (on_key && on_key(this->Interactor->GetKeyCode())) {
      this->Interactor->Render();
      return;
    }
    vtkInteractorStyleTrackballCamera::OnChar();
  }
};
KeyStyle* KeyStyle::New() { VTK_STANDARD_NEW_BODY(KeyStyle); }

}  // namespace

const std::vector<std::string>& CameraNames() {
  static const std::vector<std::string> names = {"left", "top", "oblique", "side"};
  return names;
}

void RenderOptions::Check(const ViewScene& s) const {
  if (!camera.empty() &&
      std::find(CameraNames().begin(), CameraNames().end(), camera) == CameraNames().end())
    throw InputError(fmt::format("--camera '{}': left, top, oblique or side", camera));
  if (camera == "left" && !s.left) {
    throw InputError(fmt::format(
        "--camera left: no left camera for '{}': it needs calib_pinhole.yaml with result.json "
        "(experiment registration) or calib_linear.yaml beside it, in the folder or --calib",
        s.dir.string()));
  }
  if ((width != 0 || height != 0) && (width < 16 || height < 16 || width > 8192 || height > 8192))
    throw InputError(fmt::format("--size {}x{}: each side must be in [16, 8192]", width, height));
}

void WriteSnapshot(const ViewScene& s, const RenderOptions& o, void* x_display,
                   const std::filesystem::path& png) {
  o.Check(s);
  const auto [width, height] = SizeOf(s, o);
  const VtkMessages messages;
  Scene scene(s, o);
  vtkNew<vtkRenderWindow> window;
  window->SetDisplayId(x_display);
  window->SetOffScreenRendering(1);
  window->SetMultiSamples(0);  // exact pixels: the background stays the background
  window->SetSize(width, height);
  window->AddRenderer(scene.renderer());
  scene.SetLegend(o.legend, false);
  scene.PlaceCamera(StartCamera(s, o), width, height);
  window->Render();
  vtkNew<vtkWindowToImageFilter> grab;
  grab->SetInput(window);
  grab->SetInputBufferTypeToRGB();
  grab->ReadFrontBufferOff();
  grab->Update();
  messages.ThrowIfError(fmt::format("snapshot {}", png.string()));
  vtkImageData* img = grab->GetOutput();
  const int* dims = img->GetDimensions();
  if (dims[0] != width || dims[1] != height) {
    throw std::runtime_error(fmt::format("snapshot {}: VTK rendered {}x{} instead of {}x{}",
                                         png.string(), dims[0], dims[1], width, height));
  }
  // VTK's rows run bottom-up in RGB; the PNG's top-down (WritePng takes BGR).
  const cv::Mat rgb(height, width, CV_8UC3, img->GetScalarPointer());
  cv::Mat bgr;
  cv::flip(rgb, bgr, 0);
  cv::cvtColor(bgr, bgr, cv::COLOR_RGB2BGR);
  window->Finalize();
  io::WritePng(png, bgr);
}

std::vector<std::string> KeyHelp() {
  std::vector<std::string> k;
  for (int i = 0; i < kLayerKinds; ++i) {
    k.push_back(fmt::format("{}  {} ({})", i + 1, LayerTitle(static_cast<LayerKind>(i)),
                            LayerName(static_cast<LayerKind>(i))));
  }
  k.push_back("v  next camera (left, top, oblique, side)");
  k.push_back("r  back to the start view");
  k.push_back("+ -  larger, smaller points");
  k.push_back("l  legend on or off");
  k.push_back("q  quit (mouse: left drag turns, right drag or wheel zooms, middle drag pans)");
  return k;
}

void RunWindow(const ViewScene& s, const RenderOptions& o, void* x_display, const Log& print) {
  o.Check(s);
  const auto [width, height] = SizeOf(s, o);
  const VtkMessages messages;
  Scene scene(s, o);
  vtkNew<vtkRenderWindow> window;
  window->SetDisplayId(x_display);
  window->SetSize(width, height);
  window->SetWindowName(fmt::format("mscs-twin view {}", s.dir.string()).c_str());
  window->AddRenderer(scene.renderer());
  vtkNew<vtkRenderWindowInteractor> interactor;
  interactor->SetRenderWindow(window);
  vtkNew<KeyStyle> style;
  const std::string start = StartCamera(s, o);
  style->on_key = [&](char key) {
    const int* size = window->GetSize();
    if (key >= '1' && key < '1' + kLayerKinds) {
      scene.Toggle(static_cast<LayerKind>(key - '1'));
      return true;  // also a layer the folder lacks: VTK's '3' would switch to stereo
    }
    if (key == 'v' || key == 'r') {
      const std::vector<std::string> cams = scene.Cameras();
      std::string next = start;
      if (key == 'v') {
        auto it = std::find(cams.begin(), cams.end(), scene.camera());
        next = (it == cams.end() || it + 1 == cams.end()) ? cams.front() : *(it + 1);
      }
      scene.PlaceCamera(next, size[0], size[1]);
      return true;
    }
    if (key == '+' || key == '=' || key == '-') {
      scene.ScalePoints(key == '-' ? 1 / 1.5 : 1.5, size[1]);
      return true;
    }
    if (key == 'l') {
      scene.SetLegend(!scene.legend(), true);
      return true;
    }
    return false;
  };
  interactor->SetInteractorStyle(style);
  // Before every frame: point sizes and the truth's bias follow the zoom and the window's size.
  struct Hook {
    Scene* scene;
    vtkRenderWindow* window;
  } hook{&scene, window};
  vtkNew<vtkCallbackCommand> before_render;
  before_render->SetClientData(&hook);
  before_render->SetCallback([](vtkObject*, unsigned long, void* data, void*) {
    const Hook* h = static_cast<const Hook*>(data);
    h->scene->UpdateForCamera(h->window->GetSize()[1]);
  });
  scene.renderer()->AddObserver(vtkCommand::StartEvent, before_render);
  scene.SetLegend(true, true);
  interactor->Initialize();
  scene.PlaceCamera(start, width, height);
  print("keys:");
  for (const std::string& line : KeyHelp()) print("  " + line);
  window->Render();
  messages.ThrowIfError("view");
  interactor->Start();
  window->Finalize();
}

}  // namespace twin::validation::view
