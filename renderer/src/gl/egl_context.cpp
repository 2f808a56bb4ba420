#include "egl_context.h"

#include <cstring>
#include <stdexcept>
#include <vector>

#include <epoxy/gl.h>

namespace fluoro::gl {
namespace {

bool has_ext(const char* list, const char* name) {
  if (!list) return false;
  const std::size_t n = std::strlen(name);
  for (const char* p = list; (p = std::strstr(p, name)); p += n)
    if ((p == list || p[-1] == ' ') && (p[n] == ' ' || p[n] == '\0')) return true;
  return false;
}

std::string egl_error() {
  char buf[32];
  std::snprintf(buf, sizeof buf, "EGL error 0x%04x", unsigned(eglGetError()));
  return buf;
}

}  // namespace

bool EglContext::try_display(EGLDisplay dpy, const std::string& what, std::string& why) {
  if (dpy == EGL_NO_DISPLAY) {
    why += "\n  " + what + ": no display (" + egl_error() + ")";
    return false;
  }
  EGLint major = 0, minor = 0;
  if (!eglInitialize(dpy, &major, &minor)) {
    why += "\n  " + what + ": eglInitialize failed (" + egl_error() + ")";
    return false;
  }
  auto fail = [&](const std::string& msg) {
    why += "\n  " + what + ": " + msg + " (" + egl_error() + ")";
    eglTerminate(dpy);
    return false;
  };
  if (!eglBindAPI(EGL_OPENGL_API)) return fail("no desktop OpenGL API");
  const char* exts = eglQueryString(dpy, EGL_EXTENSIONS);
  EGLConfig config = EGL_NO_CONFIG_KHR;
  if (!has_ext(exts, "EGL_KHR_no_config_context")) {
    const EGLint want[] = {EGL_SURFACE_TYPE, EGL_PBUFFER_BIT, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT,
                           EGL_NONE};
    EGLint n = 0;
    if (!eglChooseConfig(dpy, want, &config, 1, &n) || n < 1)
      return fail("no OpenGL pbuffer config");
  }
  const EGLint attrs[] = {EGL_CONTEXT_MAJOR_VERSION,
                          4,
                          EGL_CONTEXT_MINOR_VERSION,
                          5,
                          EGL_CONTEXT_OPENGL_PROFILE_MASK,
                          EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
                          EGL_NONE};
  EGLContext ctx = eglCreateContext(dpy, config, EGL_NO_CONTEXT, attrs);
  if (ctx == EGL_NO_CONTEXT) return fail("no OpenGL 4.5 core context");
  EGLSurface surf = EGL_NO_SURFACE;
  if (!has_ext(exts, "EGL_KHR_surfaceless_context")) {
    const EGLint pb[] = {EGL_WIDTH, 1, EGL_HEIGHT, 1, EGL_NONE};
    surf = eglCreatePbufferSurface(dpy, config, pb);
  }
  if (!eglMakeCurrent(dpy, surf, surf, ctx)) {
    eglDestroyContext(dpy, ctx);
    return fail("eglMakeCurrent failed");
  }
  display_ = dpy;
  context_ = ctx;
  surface_ = surf;
  platform_ = what + ", EGL " + std::to_string(major) + "." + std::to_string(minor);
  renderer_ = reinterpret_cast<const char*>(glGetString(GL_RENDERER));
  version_ = reinterpret_cast<const char*>(glGetString(GL_VERSION));
  return true;
}

EglContext::EglContext() {
  std::string why;
  const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  if (has_ext(client, "EGL_EXT_device_enumeration") && has_ext(client, "EGL_EXT_platform_device")) {
    EGLint n = 0;
    eglQueryDevicesEXT(0, nullptr, &n);
    std::vector<EGLDeviceEXT> devices(std::max(n, 0));
    if (n > 0) eglQueryDevicesEXT(n, devices.data(), &n);
    // Hardware devices first: on an NVIDIA box Mesa's software device is listed too.
    for (int pass = 0; pass < 2; ++pass)
      for (int i = 0; i < n; ++i) {
        const bool software = has_ext(eglQueryDeviceStringEXT(devices[i], EGL_EXTENSIONS),
                                      "EGL_MESA_device_software");
        if (software != (pass == 1)) continue;
        const std::string what =
            "EGL device " + std::to_string(i) + (software ? " (software)" : " (hardware)");
        if (try_display(eglGetPlatformDisplayEXT(EGL_PLATFORM_DEVICE_EXT, devices[i], nullptr),
                        what, why))
          return;
      }
    if (n == 0) why += "\n  EGL devices: none enumerated";
  } else {
    why += "\n  EGL devices: EGL_EXT_device_enumeration/EGL_EXT_platform_device not offered";
  }
  if (has_ext(client, "EGL_MESA_platform_surfaceless")) {
    if (try_display(
            eglGetPlatformDisplayEXT(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr),
            "Mesa surfaceless platform", why))
      return;
  } else {
    why += "\n  Mesa surfaceless platform: EGL_MESA_platform_surfaceless not offered";
  }
  if (try_display(eglGetDisplay(EGL_DEFAULT_DISPLAY), "default EGL display", why)) return;
  throw std::runtime_error(
      "no headless OpenGL 4.5 context could be created; tried:" + why +
      "\n(install libegl1, libegl-mesa0 and libgl1-mesa-dri for Mesa's llvmpipe)");
}

EglContext::~EglContext() {
  if (display_ == EGL_NO_DISPLAY) return;
  eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
  if (surface_ != EGL_NO_SURFACE) eglDestroySurface(display_, surface_);
  eglDestroyContext(display_, context_);
  eglTerminate(display_);
}

}  // namespace fluoro::gl
