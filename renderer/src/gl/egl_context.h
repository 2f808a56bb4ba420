// Headless OpenGL 4.5 core context through EGL, with no window and no X server.
// Tries, in order: every EGL device (hardware before Mesa's software device), Mesa's
// surfaceless platform, then the default display. The context is made current on the thread
// that constructs the object and must only be used there (one thread owns the GL context).
#pragma once

#include <string>

#include <epoxy/egl.h>

namespace fluoro::gl {

class EglContext {
 public:
  EglContext();  // throws std::runtime_error listing every display tried and why it failed
  ~EglContext();
  EglContext(const EglContext&) = delete;
  EglContext& operator=(const EglContext&) = delete;

  const std::string& platform() const { return platform_; }  // e.g. "EGL device 0 (hardware)"
  const std::string& renderer() const { return renderer_; }  // GL_RENDERER
  const std::string& version() const { return version_; }    // GL_VERSION

 private:
  bool try_display(EGLDisplay dpy, const std::string& what, std::string& why);

  EGLDisplay display_ = EGL_NO_DISPLAY;
  EGLContext context_ = EGL_NO_CONTEXT;
  EGLSurface surface_ = EGL_NO_SURFACE;
  std::string platform_, renderer_, version_;
};

}  // namespace fluoro::gl
