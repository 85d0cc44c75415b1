// Internal to the OpenGL renderer, not a public header (not installed): the headless OpenGL
// context (EGL, surfaceless or on a device, or OSMesa), the table of GL entry points loaded
// through that context's own GetProcAddress, and the guard that keeps it current. Only the GL
// headers are seen here (GL/gl.h and GL/glext.h, for the entry points' types and the constants);
// EGL's and OSMesa's stay private to gl_context.cpp, so that no other file sees them.
#pragma once

#include <GL/gl.h>
#include <GL/glext.h>

#include <memory>
#include <string>

#include "sim/scene.hpp"

namespace twin::sim::gl_detail {

// Throws std::runtime_error("OpenGL renderer: " + what).
[[noreturn]] void Fail(const std::string& what);

using GlProc = void (*)();

// A headless OpenGL 3.3 core context. GL calls go between MakeCurrent and Release on one thread.
class HeadlessContext {
 public:
  virtual ~HeadlessContext() = default;
  virtual void MakeCurrent() = 0;
  virtual void Release() = 0;
  virtual GlProc Proc(const char* name) const = 0;
};

// The context that render.gl_context names: EGL's surfaceless platform (kEgl, or EGL's device
// platform where there is none), EGL's device platform (kEglDevice) or OSMesa (kOsMesa).
std::unique_ptr<HeadlessContext> MakeHeadlessContext(GlContext kind);

// The GL entry points gl_renderer.cpp uses, from the context's GetProcAddress.
#define TWIN_GL_FUNCTIONS(X)                                   \
  X(decltype(&::glGetError), GetError)                         \
  X(decltype(&::glGetIntegerv), GetIntegerv)                   \
  X(decltype(&::glViewport), Viewport)                         \
  X(decltype(&::glEnable), Enable)                             \
  X(decltype(&::glDepthFunc), DepthFunc)                       \
  X(decltype(&::glDrawElements), DrawElements)                 \
  X(decltype(&::glReadBuffer), ReadBuffer)                     \
  X(decltype(&::glReadPixels), ReadPixels)                     \
  X(decltype(&::glPixelStorei), PixelStorei)                   \
  X(decltype(&::glFinish), Finish)                             \
  X(PFNGLGENFRAMEBUFFERSPROC, GenFramebuffers)                 \
  X(PFNGLBINDFRAMEBUFFERPROC, BindFramebuffer)                 \
  X(PFNGLFRAMEBUFFERRENDERBUFFERPROC, FramebufferRenderbuffer) \
  X(PFNGLCHECKFRAMEBUFFERSTATUSPROC, CheckFramebufferStatus)   \
  X(PFNGLDELETEFRAMEBUFFERSPROC, DeleteFramebuffers)           \
  X(PFNGLGENRENDERBUFFERSPROC, GenRenderbuffers)               \
  X(PFNGLBINDRENDERBUFFERPROC, BindRenderbuffer)               \
  X(PFNGLRENDERBUFFERSTORAGEPROC, RenderbufferStorage)         \
  X(PFNGLDELETERENDERBUFFERSPROC, DeleteRenderbuffers)         \
  X(PFNGLDRAWBUFFERSPROC, DrawBuffers)                         \
  X(PFNGLCLEARBUFFERUIVPROC, ClearBufferuiv)                   \
  X(PFNGLCLEARBUFFERFVPROC, ClearBufferfv)                     \
  X(PFNGLCREATESHADERPROC, CreateShader)                       \
  X(PFNGLSHADERSOURCEPROC, ShaderSource)                       \
  X(PFNGLCOMPILESHADERPROC, CompileShader)                     \
  X(PFNGLGETSHADERIVPROC, GetShaderiv)                         \
  X(PFNGLGETSHADERINFOLOGPROC, GetShaderInfoLog)               \
  X(PFNGLDELETESHADERPROC, DeleteShader)                       \
  X(PFNGLCREATEPROGRAMPROC, CreateProgram)                     \
  X(PFNGLATTACHSHADERPROC, AttachShader)                       \
  X(PFNGLLINKPROGRAMPROC, LinkProgram)                         \
  X(PFNGLGETPROGRAMIVPROC, GetProgramiv)                       \
  X(PFNGLGETPROGRAMINFOLOGPROC, GetProgramInfoLog)             \
  X(PFNGLDELETEPROGRAMPROC, DeleteProgram)                     \
  X(PFNGLUSEPROGRAMPROC, UseProgram)                           \
  X(PFNGLGETUNIFORMLOCATIONPROC, GetUniformLocation)           \
  X(PFNGLUNIFORMMATRIX4FVPROC, UniformMatrix4fv)               \
  X(PFNGLUNIFORM1UIPROC, Uniform1ui)                           \
  X(PFNGLGENVERTEXARRAYSPROC, GenVertexArrays)                 \
  X(PFNGLBINDVERTEXARRAYPROC, BindVertexArray)                 \
  X(PFNGLDELETEVERTEXARRAYSPROC, DeleteVertexArrays)           \
  X(PFNGLGENBUFFERSPROC, GenBuffers)                           \
  X(PFNGLBINDBUFFERPROC, BindBuffer)                           \
  X(PFNGLBUFFERDATAPROC, BufferData)                           \
  X(PFNGLDELETEBUFFERSPROC, DeleteBuffers)                     \
  X(PFNGLVERTEXATTRIBPOINTERPROC, VertexAttribPointer)         \
  X(PFNGLENABLEVERTEXATTRIBARRAYPROC, EnableVertexAttribArray)

struct Gl {
#define TWIN_GL_DECLARE(type, name) type name = nullptr;
  TWIN_GL_FUNCTIONS(TWIN_GL_DECLARE)
#undef TWIN_GL_DECLARE

  // Every entry point from c, which is current; fails on the first one it lacks.
  void Load(const HeadlessContext& c);
  // Fails if GL reports an error, naming the stage.
  void Check(const char* stage) const;
};

// The context is current exactly while one of these lives.
class Current {
 public:
  explicit Current(HeadlessContext* c) : c_(c) { c_->MakeCurrent(); }
  ~Current() { c_->Release(); }
  Current(const Current&) = delete;
  Current& operator=(const Current&) = delete;

 private:
  HeadlessContext* c_;
};

}  // namespace twin::sim::gl_detail
