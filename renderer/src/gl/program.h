// Private: shader programs (compile, link, the uniform-location cache) and GL error checks.
// Like every GL object here, programs belong to the render thread that owns the context.
#pragma once

#include <initializer_list>
#include <map>
#include <string>
#include <tuple>
#include <utility>

#include <epoxy/gl.h>

namespace fluoro::gl {

// Throws std::runtime_error naming `what` if GL recorded an error (out of memory said so).
void check_gl(const char* what);

// A linked program and the locations of its uniforms, looked up once (not per frame).
struct Program {
  GLuint id = 0;
  std::map<std::string, GLint> loc;
  GLint operator[](const char* name);
};

// Programs by fragment body and #defines, linked on first use.
class Programs {
 public:
  Programs() = default;
  Programs(const Programs&) = delete;
  Programs& operator=(const Programs&) = delete;
  ~Programs();
  // `body` is one of shaders.h's sources (compared by address); each flag that is on becomes
  // "#define <name>" ahead of the common source. `vertex`: the full-screen triangle unless
  // another of shaders.h's vertex shaders is named.
  Program& get(const char* body, std::initializer_list<std::pair<bool, const char*>> flags,
               const char* vertex = nullptr);

 private:
  std::map<std::tuple<const char*, const char*, std::string>, Program> programs_;
};

}  // namespace fluoro::gl
