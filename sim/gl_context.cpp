// The headless OpenGL contexts behind the OpenGL renderer (gl_renderer.cpp): EGL, on Mesa's
// surfaceless platform or on a device of EGL_EXT_platform_device, and OSMesa, a GL implementation
// of its own; and the loading of the GL entry points through the context's own GetProcAddress
// (eglGetProcAddress or OSMesaGetProcAddress). The EGL and OSMesa headers are included here only,
// so that they, and the window-system types they bring, stay private to this file.
//
// libOSMesa is loaded when an OSMesa context is first made, not linked: it links Mesa's
// llvmpipe and so libLLVM, whose relocation at start cost every process of the program, most of
// which never render with OSMesa, tens of milliseconds (`bench startup`).
#include "sim/gl_context.hpp"

#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <GL/osmesa.h>
#include <dlfcn.h>

#include <cstring>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "fmt/format.h"

namespace twin::sim::gl_detail {
namespace {

bool HasToken(const char* list, const char* token) {
  if (list == nullptr) return false;
  const size_t n = std::strlen(token);
  for (const char* p = list; (p = std::strstr(p, token)) != nullptr; p += n) {
    if ((p == list || p[-1] == ' ') && (p[n] == ' ' || p[n] == '\0')) return true;
  }
  return false;
}

// last renderer to let go of the surfaceless display terminates it.
std::mutex& EglMutex() {
  static std::mutex m;
  return m;
}
int& EglUsers() {
  static int n = 0;
  return n;
}

class EglContext final : public HeadlessContext {
 public:
  explicit EglContext(bool device) {
    try {
      Create(device);
    } catch (...) {
      Destroy();
      throw;
    }
  }
  ~EglContext() override { Destroy(); }

  void MakeCurrent() override {
    if (!eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, context_))
      Fail(fmt::format("EGL: eglMakeCurrent failed (error 0x{:04x})", eglGetError()));
  }
  void Release() override { eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, nullptr); }
  GlProc Proc(const char* name) const override { return eglGetProcAddress(name); }

 private:
  // The first device of EGL_EXT_platform_device that is not Mesa's software one, else that one:
  // a vendor driver (NVIDIA's has no surfaceless platform) drives its GPU this way.
  static EGLDeviceEXT PickDevice() {
    auto query_devices =
        reinterpret_cast<PFNEGLQUERYDEVICESEXTPROC>(eglGetProcAddress("eglQueryDevicesEXT"));
    auto query_string = reinterpret_cast<PFNEGLQUERYDEVICESTRINGEXTPROC>(
        eglGetProcAddress("eglQueryDeviceStringEXT"));
    if (query_devices == nullptr || query_string == nullptr)
      Fail("EGL: no eglQueryDevicesEXT / eglQueryDeviceStringEXT");
    EGLDeviceEXT devices[16];
    EGLint count = 0;
    if (!query_devices(16, devices, &count) || count < 1) Fail("EGL: no EGL device");
    for (EGLint i = 0; i < count; ++i) {
      if (!HasToken(query_string(devices[i], EGL_EXTENSIONS), "EGL_MESA_device_software"))
        return devices[i];
    }
    return devices[0];
  }

  void Create(bool device) {
    const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
    const bool surfaceless = HasToken(client, "EGL_MESA_platform_surfaceless");
    const bool has_devices = HasToken(client, "EGL_EXT_platform_device") &&
                             HasToken(client, "EGL_EXT_device_enumeration");
    device = device || !surfaceless;
    if (device && !has_devices) {
      Fail(
          "EGL: neither EGL_MESA_platform_surfaceless nor EGL_EXT_platform_device with "
          "EGL_EXT_device_enumeration (headless platforms); try render.gl_context=osmesa");
    }
    if (!HasToken(client, "EGL_KHR_client_get_all_proc_addresses"))
      Fail("EGL: no EGL_KHR_client_get_all_proc_addresses (core GL entry points)");
    auto get_display = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(
        eglGetProcAddress("eglGetPlatformDisplayEXT"));
    if (get_display == nullptr) Fail("EGL: no eglGetPlatformDisplayEXT");
    std::lock_guard lock(EglMutex());
    display_ = device ? get_display(EGL_PLATFORM_DEVICE_EXT, PickDevice(), nullptr)
                      : get_display(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
    if (display_ == EGL_NO_DISPLAY) {
      Fail(fmt::format("EGL: no {} display (error 0x{:04x})", device ? "device" : "surfaceless",
                       eglGetError()));
    }
    EGLint major = 0, minor = 0;
    if (!eglInitialize(display_, &major, &minor))
      Fail(
          fmt::format("EGL: cannot initialise the surfaceless display (error 0x{:04x}); try "
                      "render.gl_context=osmesa",
                      eglGetError()));
    initialized_ = true;
    ++EglUsers();
    const char* ext = eglQueryString(display_, EGL_EXTENSIONS);
    if (!HasToken(ext, "EGL_KHR_surfaceless_context"))
      Fail("EGL: the display has no EGL_KHR_surfaceless_context");
    if (!eglBindAPI(EGL_OPENGL_API)) Fail("EGL: cannot bind the desktop OpenGL API");
    EGLConfig config = EGL_NO_CONFIG_KHR;
    if (!HasToken(ext, "EGL_KHR_no_config_context")) {
      const EGLint want[] = {EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
      EGLint count = 0;
      if (!eglChooseConfig(display_, want, &config, 1, &count) || count < 1)
        Fail("EGL: no config renders desktop OpenGL");
    }
    const EGLint attribs[] = {EGL_CONTEXT_MAJOR_VERSION,
                              3,
                              EGL_CONTEXT_MINOR_VERSION,
                              3,
                              EGL_CONTEXT_OPENGL_PROFILE_MASK,
                              EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
                              EGL_NONE};
    context_ = eglCreateContext(display_, config, EGL_NO_CONTEXT, attribs);
    if (context_ == EGL_NO_CONTEXT) {
      Fail(fmt::format("EGL: cannot create an OpenGL 3.3 core context (error 0x{:04x})",
                       eglGetError()));
    }
  }

  void Destroy() {
    std::lock_guard lock(EglMutex());
    if (context_ != EGL_NO_CONTEXT) eglDestroyContext(display_, context_);
    context_ = EGL_NO_CONTEXT;
    if (initialized_ && --EglUsers() == 0) eglTerminate(display_);
    initialized_ = false;
  }

  EGLDisplay display_ = EGL_NO_DISPLAY;
  EGLContext context_ = EGL_NO_CONTEXT;
  bool initialized_ = false;
};

// The four OSMesa calls, from libOSMesa loaded once (never unloaded).
struct OsMesaApi {
  decltype(&OSMesaCreateContextAttribs) create = nullptr;
  decltype(&OSMesaDestroyContext) destroy = nullptr;
  decltype(&OSMesaMakeCurrent) make_current = nullptr;
  decltype(&OSMesaGetProcAddress) proc = nullptr;
};

const OsMesaApi& OsMesa() {
  static const OsMesaApi api = [] {
    void* lib = nullptr;
    std::string errors;
    for (const char* name : {"libOSMesa.so.8", "libOSMesa.so"}) {
      lib = dlopen(name, RTLD_NOW | RTLD_LOCAL);
      if (lib != nullptr) break;
      const char* e = dlerror();
      errors += (errors.empty() ? "" : "; ") + std::string(e != nullptr ? e : name);
    }
    if (lib == nullptr) Fail("OSMesa: cannot load libOSMesa (Debian's libosmesa6): " + errors);
    OsMesaApi a;
    auto load = [lib](auto* fn, const char* name) {
      *fn = reinterpret_cast<std::remove_pointer_t<decltype(fn)>>(dlsym(lib, name));
      if (*fn == nullptr) Fail(fmt::format("OSMesa: libOSMesa has no {}", name));
    };
    load(&a.create, "OSMesaCreateContextAttribs");
    load(&a.destroy, "OSMesaDestroyContext");
    load(&a.make_current, "OSMesaMakeCurrent");
    load(&a.proc, "OSMesaGetProcAddress");
    return a;
  }();
  return api;
}

class OsMesaContext final : public HeadlessContext {
 public:
  OsMesaContext() : api_(OsMesa()) {
    const int attribs[] = {OSMESA_FORMAT,
                           OSMESA_RGBA,
                           OSMESA_DEPTH_BITS,
                           0,
                           OSMESA_STENCIL_BITS,
                           0,
                           OSMESA_ACCUM_BITS,
                           0,
                           OSMESA_PROFILE,
                           OSMESA_CORE_PROFILE,
                           OSMESA_CONTEXT_MAJOR_VERSION,
                           3,
                           OSMESA_CONTEXT_MINOR_VERSION,
                           3,
                           0};
    context_ = api_.create(attribs, nullptr);
    if (context_ == nullptr) Fail("OSMesa: cannot create an OpenGL 3.3 core context");
  }
  ~OsMesaContext() override { api_.destroy(context_); }

  void MakeCurrent() override {
    // The window-system buffer is never drawn to (everything goes to framebuffer objects).
    if (!api_.make_current(context_, buffer_, GL_UNSIGNED_BYTE, 1, 1))
      Fail("OSMesa: OSMesaMakeCurrent failed");
  }
  void Release() override { api_.make_current(nullptr, nullptr, 0, 0, 0); }
  GlProc Proc(const char* name) const override { return api_.proc(name); }

 private:
  const OsMesaApi& api_;
  OSMesaContext context_ = nullptr;
  unsigned char buffer_[4] = {0, 0, 0, 0};
};

}  // namespace

void Fail(const std::string& what) {
  throw std::runtime_error(fmt::format("OpenGL renderer: {}", what));
}

std::unique_ptr<HeadlessContext> MakeHeadlessContext(GlContext kind) {
  if (kind == GlContext::kOsMesa) return std::make_unique<OsMesaContext>();
  return std::make_unique<EglContext>(kind == GlContext::kEglDevice);
}

void Gl::Load(const HeadlessContext& c) {
#define TWIN_GL_LOAD(type, name)                     \
  name = reinterpret_cast<type>(c.Proc("gl" #name)); \
  if (name == nullptr) Fail("the context has no gl" #name);
  TWIN_GL_FUNCTIONS(TWIN_GL_LOAD)
#undef TWIN_GL_LOAD
}

void Gl::Check(const char* stage) const {
  const GLenum e = GetError();
  if (e != GL_NO_ERROR) Fail(fmt::format("GL error 0x{:04x} in {}", e, stage));
}

}  // namespace twin::sim::gl_detail
