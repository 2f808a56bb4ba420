#include "program.h"

#include <cstdio>
#include <stdexcept>

#include "shaders.h"

namespace fluoro::gl {
namespace {

// Shader sources are part of the program, so a failure to build them is a bug: logic_error.
template <class GetIv, class GetLog>
void check_built(GLuint obj, GLenum status, GetIv get_iv, GetLog get_log, const char* what) {
  GLint ok = 0;
  get_iv(obj, status, &ok);
  if (ok) return;
  char log[4096];
  get_log(obj, GLsizei(sizeof log), nullptr, log);
  throw std::logic_error(std::string(what) + " failed: " + log);
}

GLuint compile(GLenum type, const std::string& src) {
  GLuint s = glCreateShader(type);
  const char* p = src.c_str();
  glShaderSource(s, 1, &p, nullptr);
  glCompileShader(s);
  check_built(s, GL_COMPILE_STATUS, glGetShaderiv, glGetShaderInfoLog, "shader compile");
  return s;
}

GLuint link(const char* vertex, const char* fragment_body, const std::string& defines) {
  const GLuint vs = compile(GL_VERTEX_SHADER, vertex);
  const GLuint fs = compile(GL_FRAGMENT_SHADER, std::string(shaders::kVersion) + defines +
                                                    shaders::kCommon + fragment_body);
  const GLuint prog = glCreateProgram();
  glAttachShader(prog, vs);
  glAttachShader(prog, fs);
  glLinkProgram(prog);
  glDeleteShader(vs);
  glDeleteShader(fs);
  check_built(prog, GL_LINK_STATUS, glGetProgramiv, glGetProgramInfoLog, "shader link");
  return prog;
}

}  // namespace

void check_gl(const char* what) {
  const GLenum e = glGetError();
  if (e == GL_OUT_OF_MEMORY) throw std::runtime_error(std::string(what) + ": GPU out of memory");
  if (e != GL_NO_ERROR) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "%s: OpenGL error 0x%04x", what, unsigned(e));
    throw std::runtime_error(buf);
  }
}

GLint Program::operator[](const char* name) {
  auto it = loc.find(name);
  if (it == loc.end()) it = loc.emplace(name, glGetUniformLocation(id, name)).first;
  return it->second;
}

Programs::~Programs() {
  for (auto& [key, p] : programs_) glDeleteProgram(p.id);
}

Program& Programs::get(const char* body, std::initializer_list<std::pair<bool, const char*>> flags,
                       const char* vertex) {
  if (!vertex) vertex = shaders::kVertex;
  std::string defines;
  for (const auto& [on, name] : flags)
    if (on) defines += std::string("#define ") + name + "\n";
  Program& p = programs_[{vertex, body, defines}];
  if (!p.id) p.id = link(vertex, body, defines);
  return p;
}

}  // namespace fluoro::gl
