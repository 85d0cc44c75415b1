// The OpenGL backend. GL decides visibility only; the exact camera model stays in sim/camera:
//  1. Each camera is rasterised as an undistorted pinhole view, oversampled (render.gl_oversample
//     texels per pixel) and wide enough for every ray of the distorted image, into integer
//     attachments: object id + 1 and face id (gl_PrimitiveID) per texel, with a float depth
//     buffer whose near and far planes hug the objects' bounding boxes.
//  2. On the CPU, each pixel's exact ray (Embree's chief ray or jittered sample) lands in one
//     texel; the faces seen by the 3x3 texels around it are intersected with that ray in double
//     precision, each followed across its mesh's edges to the face the ray really crosses, and
//     the nearest crossing wins. From there on shading.hpp does what the Embree renderer does, so
//     the two agree wherever they find the same face.
//  3. Disparity: a left surface point is seen by the right camera if the nearest crossing of the
//     ray from the right centre to the point, among the faces around its right texel and its own
//     face, is not nearer than the point by more than kOcclusionMarginMm (a shadow-map test with
//     an exact per-texel resolve).
// Defocus (rays not through the centre do not map to one texel) and shadow rays are refused.
//
// GL entry points are loaded through the context's own GetProcAddress (eglGetProcAddress or
// OSMesaGetProcAddress) into a table: libOSMesa is a GL implementation of its own, so calls
// through libGL/libOpenGL (GL_GLEXT_PROTOTYPES, or libepoxy, which dlopens libGL) would reach
// glvnd's dispatch, not the OSMesa context. The contexts and the table are in gl_context.cpp,
// which alone includes the EGL and OSMesa headers; this file sees only GL's (gl_context.hpp).
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <unordered_map>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "sim/gl_context.hpp"
#include "sim/renderer.hpp"
#include "sim/shading.hpp"

namespace twin::sim {
namespace {

using gl_detail::Current;
using gl_detail::Fail;
using gl_detail::Gl;
using gl_detail::HeadlessContext;

constexpr const char* kVertexShader = R"(#version 330 core
layout(location = 0) in vec3 p_in_object;
uniform mat4 clip_from_object;
void main() { gl_Position = clip_from_object * vec4(p_in_object, 1.0); }
)";

constexpr const char* kFragmentShader = R"(#version 330 core
uniform uint object_id;
out uvec2 id;
void main() { id = uvec2(object_id, uint(gl_PrimitiveID)); }
)";

// Barycentric slack of the containment test: a ray through a shared edge belongs to both faces.
constexpr double kBarycentricEps = 1e-9;
// Steps of the walk from a texel's face to the face that the exact ray crosses.
constexpr int kMaxWalk = 32;

// A ray's crossing of a face's plane: ray parameter and the barycentric weights of the face's
// second and third vertices.
struct FaceHit {
  double t = std::numeric_limits<double>::infinity();
  double u = 0, v = 0;
};

bool PlaneHit(const PlacedMesh& g, int face, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
              FaceHit* h) {
  const Eigen::Vector3i& f = g.object->mesh.faces[face];
  const Eigen::Vector3d& v0 = g.vertices_in_rig[f[0]];
  const Eigen::Vector3d e1 = g.vertices_in_rig[f[1]] - v0, e2 = g.vertices_in_rig[f[2]] - v0;
  const Eigen::Vector3d ng = e1.cross(e2);
  const double denom = d.dot(ng), nn = ng.squaredNorm();
  // The grazing limit of ResolveRow: such a ray does not hit the face.
  if (!(denom * denom > 1e-24 * nn * d.squaredNorm())) return false;
  h->t = (v0 - o).dot(ng) / denom;
  const Eigen::Vector3d w = o + h->t * d - v0;
  h->u = w.cross(e2).dot(ng) / nn;
  h->v = e1.cross(w).dot(ng) / nn;
  return true;
}

// Per face, the face across the edge opposite each vertex (-1: a boundary). Vertices are welded
// by position first: meshes split them along UV seams and normal creases.
std::vector<std::array<int, 3>> FaceNeighbours(const TriangleMesh& m) {
  struct PosHash {
    size_t operator()(const std::array<uint32_t, 3>& k) const {
      return std::hash<uint64_t>()((uint64_t{k[0]} << 32 | k[1]) ^
                                   (uint64_t{k[2]} * 0x9e3779b97f4a7c15ULL));
    }
  };
  std::unordered_map<std::array<uint32_t, 3>, int, PosHash> ids;
  std::vector<int> welded(m.vertices_mm.size());
  for (size_t i = 0; i < m.vertices_mm.size(); ++i) {
    const Eigen::Vector3f& p = m.vertices_mm[i];
    // +0 for -0, so that equal positions weld.
    const std::array<uint32_t, 3> key = {std::bit_cast<uint32_t>(p.x() + 0.0f),
                                         std::bit_cast<uint32_t>(p.y() + 0.0f),
                                         std::bit_cast<uint32_t>(p.z() + 0.0f)};
    welded[i] = ids.emplace(key, static_cast<int>(ids.size())).first->second;
  }
  std::vector<std::array<int, 3>> out(m.faces.size(), {-1, -1, -1});
  std::unordered_map<uint64_t, int> open;  // edge -> 3 * face + k
  open.reserve(m.faces.size() * 2);
  for (size_t f = 0; f < m.faces.size(); ++f) {
    for (int k = 0; k < 3; ++k) {
      const auto a = static_cast<uint32_t>(welded[m.faces[f][(k + 1) % 3]]);
      const auto b = static_cast<uint32_t>(welded[m.faces[f][(k + 2) % 3]]);
      const uint64_t key = uint64_t{std::min(a, b)} << 32 | std::max(a, b);
      const auto [it, inserted] = open.emplace(key, static_cast<int>(3 * f + k));
      if (inserted) continue;
      const int other = it->second;
      // A non-manifold edge links its first two faces only; the walk is a search aid.
      if (other >= 0 && out[other / 3][other % 3] < 0) {
        out[other / 3][other % 3] = static_cast<int>(f);
        out[f][k] = other / 3;
      }
      it->second = -1;
    }
  }
  return out;
}

// No default member initialisers: the per-ray arrays of these stay uninitialised (hot loop).
struct Candidate {
  int object, face;
  bool operator==(const Candidate&) const = default;
};

// The faces that one ray's walks have evaluated: a walk that reaches one of them stops, as the
// earlier walk went on from there the same way. Full, it records no more (slower, not wrong).
class Visited {
 public:
  bool Insert(const Candidate& c) {
    if (std::find(seen_, seen_ + n_, c) != seen_ + n_) return false;
    if (n_ < kSize) seen_[n_++] = c;
    return true;
  }

 private:
  static constexpr int kSize = 48;
  Candidate seen_[kSize];
  int n_ = 0;
};

// One camera's rasterised pinhole view: texel (i, j) covers normalised undistorted coordinates
// [x0 + i / sx, x0 + (i + 1) / sx) x [y0 + j / sy, ...); row j = 0 is the image's top.
struct View {
  double x0 = 0, y0 = 0, sx = 0, sy = 0;
  int width = 0, height = 0;
  std::vector<uint32_t> ids;          // per texel: object + 1 (0: nothing), face
  std::vector<int32_t> chief_texels;  // per pixel: texel of its chief ray, -1: none
  GLuint fbo = 0, color = 0, depth = 0;

  bool Texel(double xn, double yn, int* i, int* j) const {
    const double u = std::floor((xn - x0) * sx), v = std::floor((yn - y0) * sy);
    if (!(u >= 0 && u < width && v >= 0 && v < height)) return false;
    *i = static_cast<int>(u);
    *j = static_cast<int>(v);
    return true;
  }
};

struct GlObject {
  std::vector<std::array<int, 3>> neighbours;
  Eigen::AlignedBox3d box_in_object;
  GLuint vao = 0, vbo = 0, ebo = 0;
  GLsizei indices = 0;
};

class GlRenderer final : public Renderer {
 public:
  explicit GlRenderer(const Scene& scene)
      : scene_(scene),
        rig_(scene.rig),
        lights_(scene_.lights),
        arena_(scene.render.threads > 0 ? scene.render.threads : tbb::task_arena::automatic) {
    if (rig_.options().defocus.enabled)
      throw InputError("render.backend gl needs rig.defocus.enabled false");
    if (scene_.render.shadows) throw InputError("render.backend gl needs render.shadows false");
    context_ = gl_detail::MakeHeadlessContext(scene_.render.gl_context);
    meshes_.resize(scene_.objects.size());
    objects_.resize(scene_.objects.size());
    for (size_t i = 0; i < scene_.objects.size(); ++i) {
      meshes_[i].object = &scene_.objects[i];
      const TriangleMesh& m = scene_.objects[i].mesh;
      objects_[i].neighbours = FaceNeighbours(m);
      for (const Eigen::Vector3f& v : m.vertices_mm)
        objects_[i].box_in_object.extend(v.cast<double>());
    }
    for (int c = 0; c < 2; ++c) chief_dirs_[c] = ChiefRays(rig_.intrinsics(static_cast<Side>(c)));
    const Current current(context_.get());
    gl_.Load(*context_);
    try {
      CreateGlObjects();
    } catch (...) {
      DeleteGlObjects();
      throw;
    }
  }

  ~GlRenderer() override {
    try {
      const Current current(context_.get());
      DeleteGlObjects();
    } catch (...) {
      // A context that cannot be made current has lost its objects anyway.
    }
  }

  const StereoRig& rig() const override { return rig_; }

  using Renderer::Render;
  void Render(int index, Frame* out) override {
    Prepare(index);
    {
      const Current current(context_.get());
      Raster();
      ReadBack();
    }
    Frame& frame = *out;
    PrepareFrame(rig_, meshes_, index, &frame);
    ForEachRow<RowScratch>(arena_, scratch_, rig_, [&](Side side, int y, RowScratch* scratch) {
      RenderRow(side, index, y, &frame, scratch);
    });
  }

  // The bench's floor for this backend: both views rasterised, finished and read back; the hits
  // are the pixels whose chief-ray texel shows a surface.
  size_t TraceRawPrimaryRays(int index) override {
    Prepare(index);
    {
      const Current current(context_.get());
      Raster();
      gl_.Finish();
      ReadBack();
    }
    size_t hits = 0;
    for (const View& v : views_) {
      for (const int32_t t : v.chief_texels)
        hits += t >= 0 && v.ids[2 * static_cast<size_t>(t)] != 0;
    }
    return hits;
  }

 private:
  void CreateGlObjects() {
    GLint max_size = 0;
    gl_.GetIntegerv(GL_MAX_RENDERBUFFER_SIZE, &max_size);
    program_ = LinkProgram();
    clip_from_object_loc_ = gl_.GetUniformLocation(program_, "clip_from_object");
    object_id_loc_ = gl_.GetUniformLocation(program_, "object_id");
    if (clip_from_object_loc_ < 0 || object_id_loc_ < 0) Fail("the shaders lost their uniforms");
    for (int c = 0; c < 2; ++c) {
      View& v = views_[c];
      SizeView(static_cast<Side>(c), &v);
      if (v.width > max_size || v.height > max_size) {
        Fail(fmt::format(
            "camera {}'s pinhole view needs {}x{} texels, more than GL_MAX_RENDERBUFFER_SIZE {} "
            "(lower render.gl_oversample)",
            c, v.width, v.height, max_size));
      }
      gl_.GenFramebuffers(1, &v.fbo);
      gl_.GenRenderbuffers(1, &v.color);
      gl_.GenRenderbuffers(1, &v.depth);
      gl_.BindRenderbuffer(GL_RENDERBUFFER, v.color);
      gl_.RenderbufferStorage(GL_RENDERBUFFER, GL_RG32UI, v.width, v.height);
      gl_.BindRenderbuffer(GL_RENDERBUFFER, v.depth);
      gl_.RenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH_COMPONENT32F, v.width, v.height);
      gl_.BindFramebuffer(GL_FRAMEBUFFER, v.fbo);
      gl_.FramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, v.color);
      gl_.FramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, v.depth);
      const GLenum draw = GL_COLOR_ATTACHMENT0;
      gl_.DrawBuffers(1, &draw);
      gl_.ReadBuffer(GL_COLOR_ATTACHMENT0);
      const GLenum status = gl_.CheckFramebufferStatus(GL_FRAMEBUFFER);
      if (status != GL_FRAMEBUFFER_COMPLETE) {
        Fail(fmt::format("framebuffer of {}x{} RG32UI + DEPTH32F is incomplete (status 0x{:04x})",
                         v.width, v.height, status));
      }
      v.ids.resize(2 * static_cast<size_t>(v.width) * v.height);
    }
    gl_.Check("creating the framebuffers");
    for (size_t i = 0; i < objects_.size(); ++i) {
      GlObject& o = objects_[i];
      const TriangleMesh& m = scene_.objects[i].mesh;
      gl_.GenVertexArrays(1, &o.vao);
      gl_.GenBuffers(1, &o.vbo);
      gl_.GenBuffers(1, &o.ebo);
      gl_.BindVertexArray(o.vao);
      gl_.BindBuffer(GL_ARRAY_BUFFER, o.vbo);
      static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float));
      static_assert(sizeof(Eigen::Vector3i) == 3 * sizeof(GLuint));
      gl_.BufferData(GL_ARRAY_BUFFER,
                     static_cast<GLsizeiptr>(m.vertices_mm.size() * sizeof(Eigen::Vector3f)),
                     m.vertices_mm.data(), GL_STATIC_DRAW);
      gl_.BindBuffer(GL_ELEMENT_ARRAY_BUFFER, o.ebo);
      gl_.BufferData(GL_ELEMENT_ARRAY_BUFFER,
                     static_cast<GLsizeiptr>(m.faces.size() * sizeof(Eigen::Vector3i)),
                     m.faces.data(), GL_STATIC_DRAW);
      gl_.VertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, 3 * sizeof(float), nullptr);
      gl_.EnableVertexAttribArray(0);
      o.indices = static_cast<GLsizei>(3 * m.faces.size());
    }
    gl_.BindVertexArray(0);
    gl_.Check("uploading the meshes");
  }

  void DeleteGlObjects() {
    if (gl_.DeleteFramebuffers == nullptr) return;  // nothing was loaded, so nothing was made
    for (View& v : views_) {
      if (v.fbo != 0) gl_.DeleteFramebuffers(1, &v.fbo);
      if (v.color != 0) gl_.DeleteRenderbuffers(1, &v.color);
      if (v.depth != 0) gl_.DeleteRenderbuffers(1, &v.depth);
      v.fbo = v.color = v.depth = 0;
    }
    for (GlObject& o : objects_) {
      if (o.vao != 0) gl_.DeleteVertexArrays(1, &o.vao);
      if (o.vbo != 0) gl_.DeleteBuffers(1, &o.vbo);
      if (o.ebo != 0) gl_.DeleteBuffers(1, &o.ebo);
      o.vao = o.vbo = o.ebo = 0;
    }
    if (program_ != 0) gl_.DeleteProgram(program_);
    program_ = 0;
  }

  // A GL info log's first line: errors stay one line.
  static std::string FirstLine(const char* log) {
    const std::string line(log);
    return line.substr(0, line.find('\n'));
  }

  GLuint CompileShader(GLenum type, const char* source) const {
    const GLuint s = gl_.CreateShader(type);
    gl_.ShaderSource(s, 1, &source, nullptr);
    gl_.CompileShader(s);
    GLint ok = 0;
    gl_.GetShaderiv(s, GL_COMPILE_STATUS, &ok);
    if (!ok) {
      char log[512] = {0};
      gl_.GetShaderInfoLog(s, sizeof(log), nullptr, log);
      gl_.DeleteShader(s);
      Fail(fmt::format("shader does not compile: {}", FirstLine(log)));
    }
    return s;
  }

  GLuint LinkProgram() const {
    const GLuint vs = CompileShader(GL_VERTEX_SHADER, kVertexShader);
    GLuint fs = 0;
    try {
      fs = CompileShader(GL_FRAGMENT_SHADER, kFragmentShader);
    } catch (...) {
      gl_.DeleteShader(vs);
      throw;
    }
    const GLuint p = gl_.CreateProgram();
    gl_.AttachShader(p, vs);
    gl_.AttachShader(p, fs);
    gl_.LinkProgram(p);
    gl_.DeleteShader(vs);
    gl_.DeleteShader(fs);
    GLint ok = 0;
    gl_.GetProgramiv(p, GL_LINK_STATUS, &ok);
    if (!ok) {
      char log[512] = {0};
      gl_.GetProgramInfoLog(p, sizeof(log), nullptr, log);
      gl_.DeleteProgram(p);
      Fail(fmt::format("shaders do not link: {}", FirstLine(log)));
    }
    gl_.Check("building the shaders");
    return p;
  }

  // The pinhole view's extent: every chief ray, and the image's outer edge where jittered samples
  // reach, plus one pixel and the 3x3 search around a texel.
  void SizeView(Side side, View* v) const {
    const Intrinsics& in = rig_.intrinsics(side);
    const int s = scene_.render.gl_oversample;
    double x_lo = std::numeric_limits<double>::infinity(), x_hi = -x_lo, y_lo = x_lo, y_hi = -x_lo;
    auto take = [&](double xn, double yn) {
      x_lo = std::min(x_lo, xn);
      x_hi = std::max(x_hi, xn);
      y_lo = std::min(y_lo, yn);
      y_hi = std::max(y_hi, yn);
    };
    for (const Eigen::Vector3f& d : chief_dirs_[static_cast<int>(side)]) {
      if (d.allFinite())
        take(static_cast<double>(d.x()) / d.z(), static_cast<double>(d.y()) / d.z());
    }
    if (!(x_lo <= x_hi)) Fail("the camera model is invertible at no pixel");
    auto edge = [&](double x, double y) {
      Eigen::Vector3d d;
      if (PixelToRay(in, {x, y}, &d)) take(d.x(), d.y());
    };
    for (double x = -0.5; x <= in.width_px - 0.5; x += 0.5) {
      edge(x, -0.5);
      edge(x, in.height_px - 0.5);
    }
    for (double y = -0.5; y <= in.height_px - 0.5; y += 0.5) {
      edge(-0.5, y);
      edge(in.width_px - 0.5, y);
    }
    v->sx = s * in.fx_px;
    v->sy = s * in.fy_px;
    const double margin = s + 2;  // texels
    v->x0 = x_lo - margin / v->sx;
    v->y0 = y_lo - margin / v->sy;
    v->width = static_cast<int>(std::ceil((x_hi - x_lo) * v->sx + 2 * margin));
    v->height = static_cast<int>(std::ceil((y_hi - y_lo) * v->sy + 2 * margin));
    const std::vector<Eigen::Vector3f>& dirs = chief_dirs_[static_cast<int>(side)];
    v->chief_texels.assign(dirs.size(), -1);
    for (size_t p = 0; p < dirs.size(); ++p) {
      int i = 0, j = 0;
      if (dirs[p].allFinite() && v->Texel(static_cast<double>(dirs[p].x()) / dirs[p].z(),
                                          static_cast<double>(dirs[p].y()) / dirs[p].z(), &i, &j)) {
        v->chief_texels[p] = j * v->width + i;
      }
    }
  }

  // Moves the meshes' double copies to frame `index` (only objects on a z-stage move).
  void Prepare(int index) {
    for (PlacedMesh& g : meshes_) {
      const Eigen::Isometry3d pose = scene_.RigFromObject(*g.object, index);
      if (placed_ && (pose.matrix() - g.rig_from_object.matrix()).cwiseAbs().maxCoeff() == 0)
        continue;
      g.Place(pose);
    }
    placed_ = true;
  }

  // clip_from_cam of a view: texel rows and columns as above, depth from `near` to `far` (mm).
  static Eigen::Matrix4d Projection(const View& v, double near, double far) {
    Eigen::Matrix4d p = Eigen::Matrix4d::Zero();
    p(0, 0) = 2 * v.sx / v.width;
    p(0, 2) = -(2 * v.sx * v.x0 / v.width + 1);
    p(1, 1) = 2 * v.sy / v.height;
    p(1, 2) = -(2 * v.sy * v.y0 / v.height + 1);
    p(2, 2) = (far + near) / (far - near);
    p(2, 3) = -2 * far * near / (far - near);
    p(3, 2) = 1;
    return p;
  }

  void Raster() {
    gl_.UseProgram(program_);
    gl_.Enable(GL_DEPTH_TEST);
    gl_.DepthFunc(GL_LESS);
    for (int c = 0; c < 2; ++c) {
      const View& v = views_[c];
      const Eigen::Isometry3d cam_from_rig = rig_.rig_from_cam(static_cast<Side>(c)).inverse();
      // Near and far hug the objects' boxes: float depth then separates surfaces to ~1e-4 mm.
      double z_lo = std::numeric_limits<double>::infinity(), z_hi = -z_lo;
      for (size_t i = 0; i < objects_.size(); ++i) {
        const Eigen::AlignedBox3d& box = objects_[i].box_in_object;
        if (box.isEmpty()) continue;
        const Eigen::Isometry3d cam_from_object = cam_from_rig * meshes_[i].rig_from_object;
        for (int k = 0; k < 8; ++k) {
          const double z =
              (cam_from_object * box.corner(static_cast<Eigen::AlignedBox3d::CornerType>(k))).z();
          z_lo = std::min(z_lo, z);
          z_hi = std::max(z_hi, z);
        }
      }
      double far = 2, near = 1;  // nothing in front: any planes do
      if (z_hi > 0) {
        far = z_hi + 1e-3 * z_hi + 1e-3;
        near = std::max(z_lo - 1e-3 * std::abs(z_lo) - 1e-3, 1e-6 * far);
      }
      const Eigen::Matrix4d clip_from_cam = Projection(v, near, far);
      gl_.BindFramebuffer(GL_FRAMEBUFFER, v.fbo);
      gl_.Viewport(0, 0, v.width, v.height);
      const GLuint zero[4] = {0, 0, 0, 0};
      const GLfloat one = 1;
      gl_.ClearBufferuiv(GL_COLOR, 0, zero);
      gl_.ClearBufferfv(GL_DEPTH, 0, &one);
      for (size_t i = 0; i < objects_.size(); ++i) {
        if (objects_[i].indices == 0) continue;
        const Eigen::Matrix4f clip_from_object =
            (clip_from_cam * (cam_from_rig * meshes_[i].rig_from_object).matrix()).cast<float>();
        gl_.UniformMatrix4fv(clip_from_object_loc_, 1, GL_FALSE, clip_from_object.data());
        gl_.Uniform1ui(object_id_loc_, static_cast<GLuint>(i + 1));
        gl_.BindVertexArray(objects_[i].vao);
        gl_.DrawElements(GL_TRIANGLES, objects_[i].indices, GL_UNSIGNED_INT, nullptr);
      }
    }
    gl_.BindVertexArray(0);
    gl_.Check("rasterising");
  }

  void ReadBack() {
    gl_.PixelStorei(GL_PACK_ALIGNMENT, 4);
    for (View& v : views_) {
      gl_.BindFramebuffer(GL_FRAMEBUFFER, v.fbo);
      gl_.ReadPixels(0, 0, v.width, v.height, GL_RG_INTEGER, GL_UNSIGNED_INT, v.ids.data());
    }
    gl_.Check("reading the id buffers back");
  }

  // Follows face `*face` of `object` across its edges towards the ray until the ray crosses it.
  bool Locate(int object, int* face, const Eigen::Vector3d& o, const Eigen::Vector3d& d, FaceHit* h,
              Visited* visited) const {
    const PlacedMesh& g = meshes_[object];
    const std::vector<std::array<int, 3>>& next = objects_[object].neighbours;
    int f = *face;
    for (int step = 0; step < kMaxWalk; ++step) {
      if (!visited->Insert({object, f})) return false;
      if (!PlaneHit(g, f, o, d, h) || !(h->t > 0)) return false;
      // The most negative barycentric weight (of vertices 0, 1, 2) names the edge to cross.
      const double weights[3] = {1 - h->u - h->v, h->u, h->v};
      int k = -1;
      double worst = -kBarycentricEps;
      for (int i = 0; i < 3; ++i) {
        if (weights[i] < worst) {
          worst = weights[i];
          k = i;
        }
      }
      if (k < 0) {
        *face = f;
        return true;
      }
      f = next[f][k];
      if (f < 0) return false;
    }
    return false;
  }

  // The nearest crossing of ray (o, d) (rig frame) among the faces seen by the 3x3 texels around
  // (i, j) of `view` and `extra` (when not null); false when there is none, or when no face but
  // `extra` is there.
  bool NearestHit(const View& view, int i, int j, const Candidate* extra, const Eigen::Vector3d& o,
                  const Eigen::Vector3d& d, Candidate* best, FaceHit* best_hit) const {
    Candidate seen[10];
    int n = 0;
    if (extra != nullptr) seen[n++] = *extra;
    // Most texels lie inside one face's image: one candidate, found without a search.
    const size_t centre = static_cast<size_t>(j) * view.width + i;
    uint64_t same = 0;
    if (i >= 1 && j >= 1 && i + 1 < view.width && j + 1 < view.height) {
      uint64_t first;
      std::memcpy(&first, &view.ids[2 * centre], sizeof(first));
      for (int dj = -1; dj <= 1; ++dj) {
        const uint32_t* row = &view.ids[2 * (static_cast<size_t>(j + dj) * view.width + i - 1)];
        uint64_t t[3];
        std::memcpy(t, row, sizeof(t));
        same += t[0] == first && t[1] == first && t[2] == first;
      }
    }
    if (same == 3) {
      const uint32_t* id = &view.ids[2 * centre];
      if (id[0] != 0) {
        const Candidate c{static_cast<int>(id[0]) - 1, static_cast<int>(id[1])};
        if (n == 0 || !(seen[0] == c)) seen[n++] = c;
      }
    } else {
      for (int dj = -1; dj <= 1; ++dj) {
        const int jj = j + dj;
        if (jj < 0 || jj >= view.height) continue;
        for (int di = -1; di <= 1; ++di) {
          const int ii = i + di;
          if (ii < 0 || ii >= view.width) continue;
          const uint32_t* id = &view.ids[2 * (static_cast<size_t>(jj) * view.width + ii)];
          if (id[0] == 0) continue;
          const Candidate c{static_cast<int>(id[0]) - 1, static_cast<int>(id[1])};
          if (std::find(seen, seen + n, c) == seen + n) seen[n++] = c;
        }
      }
    }
    // Only `extra` around: it is the nearest surface, and its caller (the occlusion test) needs
    // no crossing of its own face.
    if (extra != nullptr && n == 1) return false;
    bool found = false;
    Visited visited;
    for (int k = 0; k < n; ++k) {
      Candidate c = seen[k];
      if (c.object >= static_cast<int>(meshes_.size()) ||
          c.face >= static_cast<int>(scene_.objects[c.object].mesh.faces.size())) {
        continue;  // not an id this renderer drew
      }
      FaceHit h;
      if (Locate(c.object, &c.face, o, d, &h, &visited) && h.t < best_hit->t) {
        *best = c;
        *best_hit = h;
        found = true;
      }
    }
    return found;
  }

  // The face texel (i, j) of camera c's view shows along ray (o, d), as query x for ResolveRow;
  // false (object -1) where none.
  bool FindTexel(int c, int i, int j, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                 RowQueries* q, int x) const {
    q->object[x] = -1;
    Candidate best{-1, -1};
    FaceHit fh;
    if (!NearestHit(views_[c], i, j, nullptr, o, d, &best, &fh)) return false;
    q->object[x] = best.object;
    q->face[x] = best.face;
    q->u[x] = static_cast<float>(fh.u);
    q->v[x] = static_cast<float>(fh.v);
    q->t_fallback[x] = fh.t;
    return true;
  }

  struct RowScratch {
    RayRow rays, sample_rays;
    RowQueries queries;
    HitRow hits, sample_hits;
    std::vector<double> disparity, vparallax;
    std::vector<uint8_t> projected;
    std::vector<Eigen::Vector3f> radiance;
    ShadeScratch shade;
  };

  void RenderRow(Side side, int frame_index, int y, Frame* frame, RowScratch* sc) const {
    const int c = static_cast<int>(side);
    const Intrinsics& in = rig_.intrinsics(side);
    const int w = in.width_px;
    const Eigen::Isometry3d& rig_from_cam = rig_.rig_from_cam(side);
    const Eigen::Matrix3d cam_from_rig_r = rig_from_cam.linear().transpose();
    const Eigen::Vector3d origin = rig_from_cam.translation();
    const int spp = scene_.render.samples_per_pixel;
    const auto light_gain = static_cast<float>(scene_.LightGain(frame_index));
    const auto no_shadows = [](const Eigen::Vector3d&, const Eigen::Vector3d&) { return false; };
    sc->hits.Resize(w);
    sc->queries.Resize(w);
    sc->radiance.assign(w, Eigen::Vector3f::Zero());

    // Chief rays: the ground truth.
    const size_t row = static_cast<size_t>(y) * w;
    CameraImages& img = frame->camera[c];
    auto* depth = img.depth_mm.ptr<float>(y);
    auto* labels = img.labels.ptr<uint8_t>(y);
    auto* normals = img.normals.empty() ? nullptr : img.normals.ptr<cv::Vec3f>(y);
    RayRow& rays = sc->rays;
    ChiefRayRow(rig_from_cam.linear(), origin, &chief_dirs_[c][row], w, &rays, nullptr);
    for (int x = 0; x < w; ++x) {
      const int32_t t = views_[c].chief_texels[row + x];
      sc->queries.object[x] = -1;
      if (t >= 0)
        FindTexel(c, t % views_[c].width, t / views_[c].width, origin, rays.Dir(x), &sc->queries,
                  x);
    }
    ResolveRow(meshes_, sc->queries.View(), rays, &sc->hits);
    WriteTruthRow(scene_, sc->hits, cam_from_rig_r, origin, depth, normals, labels);

    if (side == Side::kLeft) DisparityRow(y, sc, frame);

    if (spp == 1) {
      ShadeRow(scene_, lights_, sc->hits, rays, light_gain, false, no_shadows, &sc->shade,
               sc->radiance.data());
    } else {
      RayRow& samples = sc->sample_rays;
      sc->sample_hits.Resize(w);
      samples.Resize(w, false);
      for (int s = 0; s < spp; ++s) {
        for (int x = 0; x < w; ++x) {
          sc->queries.object[x] = -1;
          Eigen::Vector3d o_cam = Eigen::Vector3d::Zero(), d_cam = Eigen::Vector3d::UnitZ();
          bool ok = false;
          SampleRay(scene_, rig_, side, frame_index, row + x, s, x, y, &o_cam, &d_cam, &ok);
          if (!ok) continue;
          // The centre: no defocus here.
          const Eigen::Vector3d o_rig = rig_from_cam * o_cam;
          const Eigen::Vector3d d_rig = rig_from_cam.linear() * d_cam;
          for (int k = 0; k < 3; ++k) {
            samples.o[k][x] = o_rig[k];
            samples.d[k][x] = d_rig[k];
          }
          int i = 0, j = 0;
          if (views_[c].Texel(d_cam.x() / d_cam.z(), d_cam.y() / d_cam.z(), &i, &j))
            FindTexel(c, i, j, o_rig, d_rig, &sc->queries, x);
        }
        ResolveRow(meshes_, sc->queries.View(), samples, &sc->sample_hits);
        ShadeRow(scene_, lights_, sc->sample_hits, samples, light_gain, true, no_shadows,
                 &sc->shade, sc->radiance.data());
      }
      for (int x = 0; x < w; ++x) sc->radiance[x] /= static_cast<float>(spp);
    }
    DigitiseRow(scene_, rig_, frame_index, c, y, sc->radiance, img.rgb.ptr<cv::Vec3b>(y));
  }

  // For each left pixel of row y with a surface point: its exact projections into both cameras,
  // kept where the right camera sees the point.
  void DisparityRow(int y, RowScratch* sc, Frame* frame) const {
    const int w = rig_.intrinsics(Side::kLeft).width_px;
    const StereoProjector projector(rig_);
    const Eigen::Isometry3d& rig_from_right = rig_.rig_from_cam(Side::kRight);
    const Eigen::Isometry3d right_from_rig = rig_from_right.inverse();
    const Eigen::Vector3d right_centre = rig_from_right.translation();
    float* disp = frame->disparity_left.ptr<float>(y);
    float* vpar = frame->vparallax_left.ptr<float>(y);
    projector.ProjectRow(sc->hits, &sc->disparity, &sc->vparallax, &sc->projected);
    for (int x = 0; x < w; ++x) {
      disp[x] = vpar[x] = kNaN;
      if (!sc->projected[x]) continue;
      const Hit h = sc->hits.Get(x);
      const Eigen::Vector3d q = right_from_rig * h.p_in_rig;
      int i = 0, j = 0;
      if (!views_[1].Texel(q.x() / q.z(), q.y() / q.z(), &i, &j)) continue;
      const Eigen::Vector3d d = h.p_in_rig - right_centre;
      const double dist = d.norm();
      // The point's own face is a candidate, so that an unseen occluder never hides it.
      const Candidate own{h.object, h.face};
      Candidate best{-1, -1};
      FaceHit fh;
      if (NearestHit(views_[1], i, j, &own, right_centre, d / dist, &best, &fh) &&
          fh.t < dist - kOcclusionMarginMm) {
        continue;  // something is in the way
      }
      disp[x] = static_cast<float>(sc->disparity[x]);
      vpar[x] = static_cast<float>(sc->vparallax[x]);
    }
  }

  Scene scene_;
  StereoRig rig_;
  LightArrays lights_;
  mutable tbb::task_arena arena_;
  tbb::enumerable_thread_specific<RowScratch> scratch_;  // per worker, reused across frames
  std::unique_ptr<HeadlessContext> context_;
  Gl gl_;
  GLuint program_ = 0;
  GLint clip_from_object_loc_ = -1, object_id_loc_ = -1;
  std::vector<PlacedMesh> meshes_;
  std::vector<GlObject> objects_;
  View views_[2];
  bool placed_ = false;
  std::vector<Eigen::Vector3f> chief_dirs_[2];  // unit, in the camera frame; NaN: not invertible
};

}  // namespace

std::unique_ptr<Renderer> MakeGlRenderer(const Scene& scene) {
  return std::make_unique<GlRenderer>(scene);
}

}  // namespace twin::sim
