// The Renderer: GL resources and the GPU methods; the CPU method is dispatched from here too.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <optional>
#include <stdexcept>

#include <epoxy/gl.h>

#include "cpu_slices.h"
#include "egl_context.h"
#include "fluoro/renderer/reference.h"
#include "fluoro/renderer/renderer.h"
#include "shaders.h"

namespace fluoro {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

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

GLuint link(const char* fragment_body, const std::string& defines) {
  const GLuint vs = compile(GL_VERTEX_SHADER, gl::shaders::kVertex);
  const GLuint fs = compile(GL_FRAGMENT_SHADER, std::string(gl::shaders::kVersion) + defines +
                                                    gl::shaders::kCommon + fragment_body);
  const GLuint prog = glCreateProgram();
  glAttachShader(prog, vs);
  glAttachShader(prog, fs);
  glLinkProgram(prog);
  glDeleteShader(vs);
  glDeleteShader(fs);
  check_built(prog, GL_LINK_STATUS, glGetProgramiv, glGetProgramInfoLog, "shader link");
  return prog;
}

void check_gl(const char* what) {
  const GLenum e = glGetError();
  if (e == GL_OUT_OF_MEMORY) throw std::runtime_error(std::string(what) + ": GPU out of memory");
  if (e != GL_NO_ERROR) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "%s: OpenGL error 0x%04x", what, unsigned(e));
    throw std::runtime_error(buf);
  }
}

constexpr int kBrick = 8;  // voxels per brick edge in the empty-space grid

struct GpuVolume {
  std::shared_ptr<const Volume> host;
  GLuint texture = 0, occupancy = 0;
  glm::ivec3 bricks{0};
  double empty_share = 0;  // fraction of bricks that are air (after dilation)
  std::size_t bytes = 0;   // volume texture + brick grid
  TextureFormat format = TextureFormat::snorm16;
  int uploaded_z = 0;                // slices uploaded so far (staged upload)
  std::vector<std::uint8_t> marked;  // brick occupancy before dilation, while uploading
  bool complete = false;             // every slice and the brick grid are on the GPU
  // Contrast (set_vessels, add_bolus_site): a mask and distance fields over the vessels' box.
  std::vector<std::uint8_t>
      vessel_mask;           // over the box, 255 in a vessel (host copy: the sites carry it)
  GLuint vessel_bricks = 0;  // which of the box's bricks hold vessel
  glm::ivec3 vessel_lo{0}, vessel_dims{0}, vessel_nb{0};
  std::map<int, GLuint> sites;
  int next_site = 1;
  std::size_t contrast_bytes = 0;
};

void delete_textures(GpuVolume& v) {
  glDeleteTextures(1, &v.texture);
  glDeleteTextures(1, &v.occupancy);
  glDeleteTextures(1, &v.vessel_bricks);
  for (auto& [id, t] : v.sites) glDeleteTextures(1, &t);
}

// A 3D texture over a box, zero outside it (the border).
GLuint box_texture(GLenum internal, glm::ivec3 dims, GLenum format, GLenum type, const void* data,
                   GLenum filter) {
  GLuint t = 0;
  glGenTextures(1, &t);
  glBindTexture(GL_TEXTURE_3D, t);
  glTexStorage3D(GL_TEXTURE_3D, 1, internal, dims.x, dims.y, dims.z);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glTexSubImage3D(GL_TEXTURE_3D, 0, 0, 0, 0, dims.x, dims.y, dims.z, format, type, data);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, filter);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, filter);
  const float border[4] = {0, 0, 0, 0};
  glTexParameterfv(GL_TEXTURE_3D, GL_TEXTURE_BORDER_COLOR, border);
  for (GLenum w : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
    glTexParameteri(GL_TEXTURE_3D, w, GL_CLAMP_TO_BORDER);
  return t;
}

// Below this share of air bricks the per-group test costs more than it saves (measured: the
// head CT, which fills its box, ran 0.83x with skipping at 1280x960; docs/BENCHMARKS.md).
constexpr double kMinEmptyShareForSkip = 0.3;

// One byte per brick: 255 where the brick, or any of its 26 neighbours, holds a voxel above
// -1000 HU within one voxel of the brick (the reach of trilinear interpolation); 0 where every
// sample a ray can take there has mu = 0 under any model (HU <= -1000 is air for all of them).
// Built in two passes so that a staged upload spreads the voxel pass over its steps:
// mark_occupied() for slices [k0, k1), then dilate() once all are marked.
void mark_occupied(const Volume& v, glm::ivec3 nb, std::vector<std::uint8_t>& raw, int k0, int k1) {
  const glm::ivec3 n = v.grid.dims;
  auto at = [&](int i, int j, int k) -> std::uint8_t& {
    return raw[(std::size_t(k) * nb.y + j) * nb.x + i];
  };
  for (int k = k0; k < k1; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i) {
        if (v.at(i, j, k) <= -1000) continue;
        // A voxel reaches the bricks whose range, widened by one voxel, contains it.
        for (int bk = (k - 1) / kBrick; bk <= std::min(nb.z - 1, (k + 1) / kBrick); ++bk)
          for (int bj = (j - 1) / kBrick; bj <= std::min(nb.y - 1, (j + 1) / kBrick); ++bj)
            for (int bi = (i - 1) / kBrick; bi <= std::min(nb.x - 1, (i + 1) / kBrick); ++bi)
              at(std::max(bi, 0), std::max(bj, 0), std::max(bk, 0)) = 255;
      }
}

std::vector<std::uint8_t> dilate(const std::vector<std::uint8_t>& raw, glm::ivec3 nb) {
  std::vector<std::uint8_t> out(raw.size(), 0);
  auto idx = [&](int i, int j, int k) { return (std::size_t(k) * nb.y + j) * nb.x + i; };
  for (int k = 0; k < nb.z; ++k)
    for (int j = 0; j < nb.y; ++j)
      for (int i = 0; i < nb.x; ++i) {
        if (!raw[idx(i, j, k)]) continue;
        for (int dk = -1; dk <= 1; ++dk)
          for (int dj = -1; dj <= 1; ++dj)
            for (int di = -1; di <= 1; ++di) {
              const int a = i + di, b = j + dj, c = k + dk;
              if (a >= 0 && b >= 0 && c >= 0 && a < nb.x && b < nb.y && c < nb.z)
                out[idx(a, b, c)] = 255;
            }
      }
  return out;
}

// A colour texture + framebuffer of one size and format, reused across frames.
struct Target {
  GLuint fbo = 0, tex = 0;
  int cols = 0, rows = 0;
};

// A linked program and the locations of its uniforms, looked up once (not per frame).
struct Program {
  GLuint id = 0;
  std::map<std::string, GLint> loc;
  GLint operator[](const char* name) {
    auto it = loc.find(name);
    if (it == loc.end()) it = loc.emplace(name, glGetUniformLocation(id, name)).first;
    return it->second;
  }
};

}  // namespace

const char* to_string(Method m) {
  switch (m) {
    case Method::seed:
      return "seed";
    case Method::slices:
      return "slices";
    case Method::raymarch:
      return "raymarch";
    case Method::siddon:
      return "siddon";
    case Method::cpu_slices:
      return "slices-cpu";
  }
  return "?";
}

const char* to_string(TextureFormat f) {
  switch (f) {
    case TextureFormat::snorm16:
      return "snorm16";
    case TextureFormat::half16:
      return "half16";
    case TextureFormat::float32:
      return "float32";
  }
  return "?";
}

TextureFormat texture_format_from_string(const std::string& s) {
  for (TextureFormat f : {TextureFormat::snorm16, TextureFormat::half16, TextureFormat::float32})
    if (s == to_string(f)) return f;
  throw std::invalid_argument("texture format must be snorm16, half16 or float32 (got '" + s +
                              "')");
}

Method method_from_string(const std::string& s) {
  for (Method m :
       {Method::seed, Method::slices, Method::raymarch, Method::siddon, Method::cpu_slices})
    if (s == to_string(m)) return m;
  throw std::invalid_argument(
      "method must be one of seed, slices, raymarch, siddon, slices-cpu (got '" + s + "')");
}

double default_step(Method m) {
  switch (m) {
    case Method::raymarch:
      return 0.5;  // see docs/PHYSICS.md: the accuracy study
    case Method::slices:
    case Method::cpu_slices:
      return 1.0;
    default:
      return 0.0;
  }
}

struct Renderer::Impl {
  gl::EglContext ctx;
  GLuint vao = 0, lut = 0;
  std::map<std::pair<const char*, std::string>, Program>
      programs;                   // by body and defines, linked on first use
  std::vector<float> readback_f;  // read-back staging, reused across frames
  std::vector<std::uint8_t> readback_rgba;
  std::optional<Attenuation> lut_for;
  std::map<int, GpuVolume> volumes;
  int next_id = 1;
  Target float_target, byte_target, channel_target;
  GLuint bins = 0;                                // Beam: the spectral table, one texel per bin
  std::shared_ptr<const SpectralTable> bins_for;  // the table in it
  GLint max_3d = 0;
  struct Last {
    int volume = 0;
    Projection projection;
    RenderSettings settings;
    RenderResult result;
  };
  std::optional<Last> last;  // the previous frame, for RenderSettings::reuse_unchanged

  Impl() {
    glGetIntegerv(GL_MAX_3D_TEXTURE_SIZE, &max_3d);
    GLint max_1d = 0;
    glGetIntegerv(GL_MAX_TEXTURE_SIZE, &max_1d);
    if (max_1d < Attenuation::kLutSize)
      throw std::runtime_error("GL_MAX_TEXTURE_SIZE " + std::to_string(max_1d) +
                               " is too small for the HU lookup table");
    glGenVertexArrays(1, &vao);
    glGenTextures(1, &lut);
    glBindTexture(GL_TEXTURE_1D, lut);
    glTexStorage1D(GL_TEXTURE_1D, 1, GL_R32F, Attenuation::kLutSize);
    glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    glGenTextures(1, &bins);
    glBindTexture(GL_TEXTURE_1D, bins);
    glTexStorage1D(GL_TEXTURE_1D, 1, GL_RGBA32F, GLsizei(kMaxSpectralBins));
    glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    check_gl("renderer set-up");
  }

  ~Impl() {
    for (auto& [id, v] : volumes) delete_textures(v);
    for (Target* t : {&float_target, &byte_target, &channel_target}) {
      glDeleteFramebuffers(1, &t->fbo);
      glDeleteTextures(1, &t->tex);
    }
    glDeleteTextures(1, &lut);
    glDeleteTextures(1, &bins);
    for (auto& [key, p] : programs) glDeleteProgram(p.id);
    glDeleteVertexArrays(1, &vao);
  }

  Program& program(const char* body, std::initializer_list<std::pair<bool, const char*>> flags) {
    std::string defines;
    for (const auto& [on, name] : flags)
      if (on) defines += std::string("#define ") + name + "\n";
    Program& p = programs[{body, defines}];
    if (!p.id) p.id = link(body, defines);
    return p;
  }

  void use_spectrum(const std::shared_ptr<const SpectralTable>& t) {
    if (bins_for == t) return;
    const auto& mu = t->mu_rho();
    const auto& f = t->spectrum().fluence;
    if (mu.empty() || mu.size() > kMaxSpectralBins)
      throw std::invalid_argument("beam: " + std::to_string(mu.size()) + " energy bins; 1 to " +
                                  std::to_string(kMaxSpectralBins) + " are supported");
    std::vector<float> texels;
    for (std::size_t k = 0; k < mu.size(); ++k) {
      const auto m = [&](Material x) { return float(mu[k][std::size_t(x)]); };
      texels.insert(texels.end(), {m(Material::soft_tissue), m(Material::bone), m(Material::iodine),
                                   float(f[k])});
    }
    glBindTexture(GL_TEXTURE_1D, bins);
    glTexSubImage1D(GL_TEXTURE_1D, 0, 0, GLsizei(mu.size()), GL_RGBA, GL_FLOAT, texels.data());
    bins_for = t;
  }

  void use_attenuation(const Attenuation& a) {
    if (lut_for && *lut_for == a) return;  // the LUT is tiny, but unchanged is free
    const auto table = a.lut();
    glBindTexture(GL_TEXTURE_1D, lut);
    glTexSubImage1D(GL_TEXTURE_1D, 0, 0, Attenuation::kLutSize, GL_RED, GL_FLOAT, table.data());
    lut_for = a;
  }

  Target& target(Target& t, int cols, int rows, GLenum format) {
    if (t.fbo && t.cols == cols && t.rows == rows) return t;
    if (t.fbo) {
      glDeleteFramebuffers(1, &t.fbo);
      glDeleteTextures(1, &t.tex);
    }
    glGenTextures(1, &t.tex);
    glBindTexture(GL_TEXTURE_2D, t.tex);
    glTexStorage2D(GL_TEXTURE_2D, 1, format, cols, rows);
    glGenFramebuffers(1, &t.fbo);
    glBindFramebuffer(GL_FRAMEBUFFER, t.fbo);
    glFramebufferTexture2D(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_TEXTURE_2D, t.tex, 0);
    if (glCheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
      throw std::runtime_error("render target " + std::to_string(cols) + "x" +
                               std::to_string(rows) + " is incomplete");
    check_gl("render target");
    t.cols = cols;
    t.rows = rows;
    return t;
  }

  // IODINE: the vessel box, its distance fields (texture units 4..) and the boluses; `sites`
  // are the boluses' distinct sites in texture order (collected by render()).
  void set_iodine(Program& prog, const GpuVolume& gv, const Contrast& c,
                  const std::vector<int>& sites) {
    auto set3 = [&](const char* name, glm::dvec3 x) {
      glUniform3f(prog[name], float(x.x), float(x.y), float(x.z));
    };
    set3("u_vlo", glm::dvec3(gv.vessel_lo));
    set3("u_vdims", glm::dvec3(gv.vessel_dims));
    glUniform1i(prog["u_vessel_bricks"], 8);
    glActiveTexture(GL_TEXTURE8);
    glBindTexture(GL_TEXTURE_3D, gv.vessel_bricks);
    set3("u_vbrick_dims", glm::dvec3(gv.vessel_nb * kBrick));
    std::vector<GLfloat> a, sel, rate;
    for (const IodineBolus& bolus : c.boluses) {
      const auto at = std::find(sites.begin(), sites.end(), bolus.site) - sites.begin();
      a.insert(a.end(), {GLfloat(c.time_s - bolus.start_s), GLfloat(1.0 / bolus.speed_mm_s),
                         GLfloat(bolus.peak_mg_ml), GLfloat(bolus.alpha)});
      for (int k = 0; k < 4; ++k) sel.push_back(k == at ? 1.0f : 0.0f);
      rate.push_back(GLfloat(1.0 / bolus.tau_peak_s));
    }
    for (std::size_t k = 0; k < std::size_t(kMaxBolusSites); ++k) {
      const std::string name = "u_site" + std::to_string(k);
      glUniform1i(prog[name.c_str()], GLint(4 + k));
      glActiveTexture(GLenum(GL_TEXTURE4 + k));
      glBindTexture(GL_TEXTURE_3D, k < sites.size() ? gv.sites.at(sites[k]) : 0);
    }
    glUniform4fv(prog["u_bolus_a"], GLsizei(c.boluses.size()), a.data());
    glUniform4fv(prog["u_bolus_site"], GLsizei(c.boluses.size()), sel.data());
    glUniform1fv(prog["u_bolus_rate"], GLsizei(c.boluses.size()), rate.data());
  }

  // Uniforms shared by every GPU method: the pixel grid mapped into index space and LPS mm.
  void set_common(Program& prog, const GpuVolume& gv, const Projection& p, const Attenuation& att,
                  bool linear_mu) {
    const VolumeGrid& g = gv.host->grid;
    const glm::dmat3 inv = glm::inverse(g.index_to_lps_linear());
    const double pu = p.detector.width_mm / p.detector.cols,
                 pv = p.detector.height_mm / p.detector.rows;
    const glm::dvec3 mm0 =
        p.detector_centre - 0.5 * p.detector.cols * pu * p.u - 0.5 * p.detector.rows * pv * p.v;
    const glm::dvec3 mm_u = pu * p.u, mm_v = pv * p.v;
    auto set3 = [&](const char* name, glm::dvec3 x) {
      glUniform3f(prog[name], float(x.x), float(x.y), float(x.z));
    };
    glUseProgram(prog.id);
    set3("u_dims", glm::dvec3(g.dims));
    set3("u_src", g.lps_to_index(p.source));
    set3("u_pix0", inv * (mm0 - g.origin));
    set3("u_pix_u", inv * mm_u);
    set3("u_pix_v", inv * mm_v);
    set3("u_src_mm", p.source);
    set3("u_mm0", mm0);
    set3("u_mm_u", mm_u);
    set3("u_mm_v", mm_v);
    if (linear_mu) {
      const Attenuation::Pieces q = att.pieces();
      glUniform4f(prog["u_mu_a"], float(q.a0), float(q.b0), float(q.a1), float(q.b1));
      glUniform3f(prog["u_mu_b"], float(std::min(q.knee, 1e30)), float(q.a2), float(q.b2));
    } else {
      // snorm texel value h = HU / 32767 -> LUT coordinate of that HU's texel.
      const double n = Attenuation::kLutSize;
      const double per = (Attenuation::kLutHuHi - Attenuation::kLutHuLo) / (n - 1);
      glUniform2f(prog["u_lut_map"], float(32767.0 / per / n),
                  float((-Attenuation::kLutHuLo / per + 0.5) / n));
    }
    glUniform1i(prog["u_volume"], 0);
    glUniform1i(prog["u_lut"], 1);
    glActiveTexture(GL_TEXTURE0);
    glBindTexture(GL_TEXTURE_3D, gv.texture);
    glActiveTexture(GL_TEXTURE1);
    glBindTexture(GL_TEXTURE_1D, lut);
    glUniform1i(prog["u_occupancy"], 2);
    glActiveTexture(GL_TEXTURE2);
    glBindTexture(GL_TEXTURE_3D, gv.occupancy);
    set3("u_occ_dims", glm::dvec3(gv.bricks * kBrick));
  }
};

Renderer::Renderer() : impl_(std::make_unique<Impl>()) {}
Renderer::~Renderer() = default;

std::string Renderer::gl_renderer() const { return impl_->ctx.renderer(); }
std::string Renderer::gl_version() const { return impl_->ctx.version(); }
std::string Renderer::egl_platform() const { return impl_->ctx.platform(); }

int Renderer::add_volume(std::shared_ptr<const Volume> v, TextureFormat format) {
  const int id = begin_volume(std::move(v), format);
  try {
    while (!upload_step(id)) {
    }
  } catch (...) {
    remove_volume(id);
    throw;
  }
  return id;
}

int Renderer::begin_volume(std::shared_ptr<const Volume> v, TextureFormat format) {
  if (!v || v->hu.size() != v->grid.voxel_count())
    throw std::invalid_argument("volume data does not match its dims");
  v->grid.validate();
  const glm::ivec3 n = v->grid.dims;
  if (n.x > impl_->max_3d || n.y > impl_->max_3d || n.z > impl_->max_3d)
    throw std::runtime_error(v->name + ": " + std::to_string(n.x) + "x" + std::to_string(n.y) +
                             "x" + std::to_string(n.z) + " exceeds the GPU's 3D texture limit of " +
                             std::to_string(impl_->max_3d) + " per axis");
  while (glGetError() != GL_NO_ERROR) {
  }
  GpuVolume gv;
  gv.host = v;
  gv.format = format;
  gv.bytes = v->grid.voxel_count() * (format == TextureFormat::float32 ? 4 : 2);
  glGenTextures(1, &gv.texture);
  glBindTexture(GL_TEXTURE_3D, gv.texture);
  glTexStorage3D(GL_TEXTURE_3D, 1,
                 format == TextureFormat::snorm16  ? GL_R16_SNORM
                 : format == TextureFormat::half16 ? GL_R16F
                                                   : GL_R32F,
                 n.x, n.y, n.z);
  if (glGetError() != GL_NO_ERROR) {
    glDeleteTextures(1, &gv.texture);
    throw std::runtime_error(v->name + ": not enough GPU memory for " +
                             std::to_string(gv.bytes >> 20) + " MiB");
  }
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  for (GLenum w : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
    glTexParameteri(GL_TEXTURE_3D, w, GL_CLAMP_TO_EDGE);
  const int id = impl_->next_id++;
  impl_->volumes[id] = std::move(gv);
  return id;
}

bool Renderer::upload_step(int id, std::size_t max_bytes) {
  auto it = impl_->volumes.find(id);
  if (it == impl_->volumes.end())
    throw std::invalid_argument("no volume with id " + std::to_string(id));
  GpuVolume& gv = it->second;
  if (gv.complete) return true;
  const Volume& v = *gv.host;
  const glm::ivec3 n = v.grid.dims;
  const bool snorm = gv.format == TextureFormat::snorm16;
  glBindTexture(GL_TEXTURE_3D, gv.texture);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  // Slabs through a small staging buffer: padding (-2048, -3024 HU) is clamped to -1024 so
  // that interpolation next to it sees air, and no full host copy is made.
  const std::size_t slice = std::size_t(n.x) * n.y;
  const int slab = std::max(1, int(std::min<std::size_t>(max_bytes, 8u << 20) / (slice * 2)));
  const int z = gv.uploaded_z, nz = std::min(slab, n.z - z);
  const std::int16_t* src = v.hu.data() + slice * z;
  if (snorm) {
    std::vector<std::int16_t> staging(slice * nz);
    for (std::size_t k = 0; k < staging.size(); ++k) staging[k] = std::max(src[k], kHuAirClamp);
    glTexSubImage3D(GL_TEXTURE_3D, 0, 0, 0, z, n.x, n.y, nz, GL_RED, GL_SHORT, staging.data());
  } else {
    std::vector<float> staging(slice * nz);  // GL rounds to half for half16
    for (std::size_t k = 0; k < staging.size(); ++k)
      staging[k] = float(std::max(src[k], kHuAirClamp)) / 32767.0f;
    glTexSubImage3D(GL_TEXTURE_3D, 0, 0, 0, z, n.x, n.y, nz, GL_RED, GL_FLOAT, staging.data());
  }
  gv.bricks = (n + kBrick - 1) / kBrick;
  if (gv.marked.empty()) gv.marked.assign(std::size_t(gv.bricks.x) * gv.bricks.y * gv.bricks.z, 0);
  mark_occupied(v, gv.bricks, gv.marked, z, z + nz);
  gv.uploaded_z += nz;
  if (gv.uploaded_z < n.z) {
    check_gl("volume upload");
    return false;
  }
  const auto occ = dilate(gv.marked, gv.bricks);
  gv.marked = {};
  glGenTextures(1, &gv.occupancy);
  glBindTexture(GL_TEXTURE_3D, gv.occupancy);
  glTexStorage3D(GL_TEXTURE_3D, 1, GL_R8, gv.bricks.x, gv.bricks.y, gv.bricks.z);
  glTexSubImage3D(GL_TEXTURE_3D, 0, 0, 0, 0, gv.bricks.x, gv.bricks.y, gv.bricks.z, GL_RED,
                  GL_UNSIGNED_BYTE, occ.data());
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
  glTexParameteri(GL_TEXTURE_3D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
  for (GLenum w : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R})
    glTexParameteri(GL_TEXTURE_3D, w, GL_CLAMP_TO_EDGE);
  gv.bytes += occ.size();
  gv.empty_share = double(std::count(occ.begin(), occ.end(), 0)) / double(occ.size());
  check_gl("volume upload");
  gv.complete = true;
  return true;
}

void Renderer::remove_volume(int id) {
  auto it = impl_->volumes.find(id);
  if (it == impl_->volumes.end())
    throw std::invalid_argument("no volume with id " + std::to_string(id));
  delete_textures(it->second);
  impl_->volumes.erase(it);
  if (impl_->last && impl_->last->volume == id) impl_->last.reset();
}

int Renderer::max_texture_3d() const { return impl_->max_3d; }

std::size_t Renderer::gpu_bytes(int id) const {
  auto it = impl_->volumes.find(id);
  if (it == impl_->volumes.end())
    throw std::invalid_argument("no volume with id " + std::to_string(id));
  return it->second.bytes + it->second.contrast_bytes;
}

std::vector<int> Renderer::volume_ids() const {
  std::vector<int> ids;
  for (const auto& [id, v] : impl_->volumes) ids.push_back(id);
  return ids;
}

namespace {

GpuVolume& find_volume(std::map<int, GpuVolume>& volumes, int id) {
  auto it = volumes.find(id);
  if (it == volumes.end()) throw std::invalid_argument("no volume with id " + std::to_string(id));
  return it->second;
}

}  // namespace

void Renderer::set_vessels(int volume_id, const VesselMap& map) {
  GpuVolume& gv = find_volume(impl_->volumes, volume_id);
  const VolumeGrid& g = gv.host->grid;
  // The grids' geometry is the caller's to check (within its tolerance); the voxels must match.
  if (map.grid.dims != g.dims || map.label.size() != g.voxel_count())
    throw std::invalid_argument("labels: the vessel map's grid is not the volume's");
  const glm::ivec3 n = g.dims;
  glm::ivec3 lo = n, hi(-1);
  for (int k = 0; k < n.z; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i)
        if (map.label[(std::size_t(k) * n.y + j) * n.x + i]) {
          lo = glm::min(lo, glm::ivec3(i, j, k));
          hi = glm::max(hi, glm::ivec3(i, j, k));
        }
  glDeleteTextures(1, &gv.vessel_bricks);
  for (auto& [id, t] : gv.sites) glDeleteTextures(1, &t);
  gv.vessel_mask.clear();
  gv.vessel_bricks = 0;
  gv.sites.clear();
  gv.contrast_bytes = 0;
  if (hi.x < 0) return;  // no vessel voxel: nothing to fill
  // One voxel of margin, so the distance fields can be extended past the vessel wall.
  lo = glm::max(lo - 1, glm::ivec3(0));
  hi = glm::min(hi + 1, n - 1);
  gv.vessel_lo = lo;
  gv.vessel_dims = hi - lo + 1;
  const glm::ivec3 d = gv.vessel_dims;
  std::vector<std::uint8_t> mask(std::size_t(d.x) * d.y * d.z);
  for (int k = 0; k < d.z; ++k)
    for (int j = 0; j < d.y; ++j)
      for (int i = 0; i < d.x; ++i)
        mask[(std::size_t(k) * d.y + j) * d.x + i] =
            map.label[(std::size_t(k + lo.z) * n.y + j + lo.y) * n.x + i + lo.x] ? 255 : 0;
  // Vessels are thin tubes in a large box: bricks with no vessel voxel within reach of a
  // sample's trilinear footprint are skipped by the iodine march, as air is by the main one.
  const glm::ivec3 nb = (d + kBrick - 1) / kBrick;
  std::vector<std::uint8_t> raw(std::size_t(nb.x) * nb.y * nb.z, 0);
  for (int k = 0; k < d.z; ++k)
    for (int j = 0; j < d.y; ++j)
      for (int i = 0; i < d.x; ++i) {
        if (!mask[(std::size_t(k) * d.y + j) * d.x + i]) continue;
        for (int bk = std::max(k - 1, 0) / kBrick; bk <= std::min(nb.z - 1, (k + 1) / kBrick); ++bk)
          for (int bj = std::max(j - 1, 0) / kBrick; bj <= std::min(nb.y - 1, (j + 1) / kBrick);
               ++bj)
            for (int bi = std::max(i - 1, 0) / kBrick; bi <= std::min(nb.x - 1, (i + 1) / kBrick);
                 ++bi)
              raw[(std::size_t(bk) * nb.y + bj) * nb.x + bi] = 255;
      }
  const auto bricks = dilate(raw, nb);
  gv.vessel_bricks = box_texture(GL_R8, nb, GL_RED, GL_UNSIGNED_BYTE, bricks.data(), GL_NEAREST);
  gv.vessel_nb = nb;
  gv.vessel_mask = std::move(mask);
  gv.contrast_bytes = bricks.size();
  check_gl("vessel mask");
}

bool Renderer::has_vessels(int volume_id) const {
  return find_volume(impl_->volumes, volume_id).vessel_bricks != 0;
}

int Renderer::add_bolus_site(int volume_id, const std::vector<float>& distance_mm) {
  GpuVolume& gv = find_volume(impl_->volumes, volume_id);
  const VolumeGrid& g = gv.host->grid;
  if (!gv.vessel_bricks)
    throw std::invalid_argument("volume " + std::to_string(volume_id) + " has no vessels");
  if (distance_mm.size() != g.voxel_count())
    throw std::invalid_argument("distance field: " + std::to_string(distance_mm.size()) +
                                " voxels for a grid of " + std::to_string(g.voxel_count()));
  if (gv.sites.size() >= std::size_t(kMaxBolusSites))
    throw std::invalid_argument("at most " + std::to_string(kMaxBolusSites) +
                                " injection sites per volume at a time");
  // Cropped to the vessels' box, and extended one voxel outward (each outside voxel takes its
  // nearest reached neighbour's distance) so trilinear filtering at the wall blends distances
  // of the same vessel rather than a sentinel. Each texel pairs the vessel mask (its partial
  // volume at the wall) with the distance, so a sample takes one fetch per site. Unreached
  // voxels hold a distance no bolus arrives over (half float's largest finite).
  constexpr float kNever = 65000.0f;
  const glm::ivec3 n = g.dims, lo = gv.vessel_lo, d = gv.vessel_dims;
  auto full = [&](int i, int j, int k) {
    return distance_mm[(std::size_t(k + lo.z) * n.y + j + lo.y) * n.x + i + lo.x];
  };
  std::vector<float> box(std::size_t(d.x) * d.y * d.z * 2, kNever);
  for (int k = 0; k < d.z; ++k)
    for (int j = 0; j < d.y; ++j)
      for (int i = 0; i < d.x; ++i) {
        float v = full(i, j, k);
        if (!std::isfinite(v)) {
          for (int dk = -1; dk <= 1; ++dk)
            for (int dj = -1; dj <= 1; ++dj)
              for (int di = -1; di <= 1; ++di) {
                const int a = i + di, b = j + dj, c = k + dk;
                if (a >= 0 && b >= 0 && c >= 0 && a < d.x && b < d.y && c < d.z)
                  v = std::min(v, full(a, b, c));
              }
        }
        const std::size_t at = (std::size_t(k) * d.y + j) * d.x + i;
        box[2 * at] = gv.vessel_mask[at] ? 1.0f : 0.0f;
        box[2 * at + 1] = std::isfinite(v) ? std::min(v, kNever) : kNever;
      }
  const GLuint t = box_texture(GL_RG16F, d, GL_RG, GL_FLOAT, box.data(), GL_LINEAR);
  check_gl("bolus distance field");
  const int id = gv.next_site++;
  gv.sites[id] = t;
  gv.contrast_bytes += box.size() * 2;  // two halves per voxel
  return id;
}

void Renderer::remove_bolus_site(int volume_id, int site) {
  GpuVolume& gv = find_volume(impl_->volumes, volume_id);
  auto it = gv.sites.find(site);
  if (it == gv.sites.end())
    throw std::invalid_argument("no injection site " + std::to_string(site));
  glDeleteTextures(1, &it->second);
  gv.sites.erase(it);
  gv.contrast_bytes -= std::size_t(gv.vessel_dims.x) * gv.vessel_dims.y * gv.vessel_dims.z * 4;
  if (impl_->last && impl_->last->volume == volume_id) impl_->last.reset();
}

namespace {

// Bilinear resampling of a coarse image onto a finer pixel grid covering the same detector.
Image upsample(const Image& c, int cols, int rows) {
  Image out(cols, rows);
  for (int j = 0; j < rows; ++j) {
    const double y = std::clamp((j + 0.5) * c.rows / rows - 0.5, 0.0, double(c.rows - 1));
    const int y0 = std::min(int(y), std::max(c.rows - 2, 0)), y1 = std::min(y0 + 1, c.rows - 1);
    const double fy = y - y0;
    for (int i = 0; i < cols; ++i) {
      const double x = std::clamp((i + 0.5) * c.cols / cols - 0.5, 0.0, double(c.cols - 1));
      const int x0 = std::min(int(x), std::max(c.cols - 2, 0)), x1 = std::min(x0 + 1, c.cols - 1);
      const double fx = x - x0;
      const double a = c.at(x0, y0) + fx * (c.at(x1, y0) - c.at(x0, y0));
      const double b = c.at(x0, y1) + fx * (c.at(x1, y1) - c.at(x0, y1));
      out.at(i, j) = a + fy * (b - a);
    }
  }
  return out;
}

}  // namespace

RenderResult Renderer::render(int volume_id, const Projection& p, const RenderSettings& s) {
  if (s.reuse_unchanged) {
    auto& last = impl_->last;
    if (last && last->volume == volume_id && last->projection == p && last->settings == s &&
        impl_->volumes.count(volume_id)) {
      RenderResult r = last->result;
      r.reused = true;
      r.render_ms = r.readback_ms = 0.0;
      return r;
    }
    RenderSettings fresh = s;
    fresh.reuse_unchanged = false;
    RenderResult r = render(volume_id, p, fresh);
    last = Impl::Last{volume_id, p, s, r};
    return r;
  }
  if (s.rays_per_voxel > 0.0) {
    if (!std::isfinite(s.rays_per_voxel) || s.rays_per_voxel > 16.0)
      throw std::invalid_argument("rays-per-voxel must be in (0, 16]");
    auto it = impl_->volumes.find(volume_id);
    if (it == impl_->volumes.end())
      throw std::invalid_argument("no volume with id " + std::to_string(volume_id));
    const VolumeGrid& g = it->second.host->grid;
    const double voxel = std::min({g.spacing.x, g.spacing.y, g.spacing.z});
    // Pixel pitch at the isocentre: detector pitch / magnification (SID / SOD).
    const double sod = glm::dot(g.box_centre_lps() - p.source, p.d);
    const double scale = sod > 0 ? sod / p.sid_mm : 1.0;
    const double want = voxel / s.rays_per_voxel;
    const int cols = p.detector.cols, rows = p.detector.rows;
    const int rc = std::clamp(int(std::ceil(p.detector.width_mm * scale / want)), 1, cols);
    const int rr = std::clamp(int(std::ceil(p.detector.height_mm * scale / want)), 1, rows);
    RenderSettings inner = s;
    inner.rays_per_voxel = 0.0;
    if (rc == cols && rr == rows) return render(volume_id, p, inner);
    Projection coarse = p;
    coarse.detector.cols = rc;
    coarse.detector.rows = rr;
    RenderResult r = render(volume_id, coarse, inner);
    const auto t = Clock::now();
    r.line_integral = upsample(r.line_integral, cols, rows);
    r.render_ms += ms_since(t);
    return r;
  }
  auto it = impl_->volumes.find(volume_id);
  if (it == impl_->volumes.end())
    throw std::invalid_argument("no volume with id " + std::to_string(volume_id));
  const GpuVolume& gv = it->second;
  if (!gv.complete)
    throw std::invalid_argument("volume " + std::to_string(volume_id) + " is still uploading");
  const VolumeGrid& g = gv.host->grid;
  validate(p.detector);
  RenderResult r;
  const int cols = p.detector.cols, rows = p.detector.rows;
  r.ray_cols = cols;
  r.ray_rows = rows;

  if (s.method == Method::siddon) {
    const auto t = Clock::now();
    r.line_integral = render_siddon(*gv.host, p, s.attenuation);
    r.render_ms = ms_since(t);
    return r;
  }

  r.step = s.step > 0 ? s.step : default_step(s.method);
  if (s.method == Method::cpu_slices) {
    if (!std::isfinite(r.step) || r.step < 0.01 || r.step > 64.0)
      throw std::invalid_argument("step must be between 0.01 and 64 voxels");
    const auto stack = detail::slice_stack(g, p, r.step);
    const auto t = Clock::now();
    r.line_integral = detail::render_cpu_slices(*gv.host, p, s.attenuation, stack);
    r.render_ms = ms_since(t);
    r.step = stack.spacing;
    r.slice_axis = stack.axis;
    r.slice_count = stack.planes;
    return r;
  }
  if (s.method != Method::seed && (!std::isfinite(r.step) || r.step < 0.01 || r.step > 64.0))
    throw std::invalid_argument("step must be between 0.01 and 64 voxels");
  impl_->use_attenuation(s.attenuation);
  const bool seed = s.method == Method::seed;
  const bool channels = bool(s.beam.table);
  const bool iodine = !s.contrast.boluses.empty();
  std::vector<int> sites;  // the boluses' distinct sites, in texture order
  if (channels && s.method != Method::raymarch)
    throw std::invalid_argument("method: a polychromatic beam renders with raymarch only (got " +
                                std::string(to_string(s.method)) + ")");
  if (iodine && !channels)
    throw std::invalid_argument("contrast: iodine needs a beam table (RenderSettings::beam)");
  if (iodine) {
    if (!gv.vessel_bricks)
      throw std::invalid_argument("contrast: volume " + std::to_string(volume_id) +
                                  " has no vessels");
    if (s.contrast.boluses.size() > std::size_t(kMaxBoluses))
      throw std::invalid_argument("contrast: at most " + std::to_string(kMaxBoluses) +
                                  " boluses per frame");
    for (const IodineBolus& b : s.contrast.boluses) {
      if (!gv.sites.count(b.site))
        throw std::invalid_argument("contrast: no injection site " + std::to_string(b.site));
      if (std::find(sites.begin(), sites.end(), b.site) == sites.end()) sites.push_back(b.site);
    }
    if (sites.size() > std::size_t(kMaxBolusSites))
      throw std::invalid_argument("contrast: at most " + std::to_string(kMaxBolusSites) +
                                  " sites per frame");
  }
  if (channels) impl_->use_spectrum(s.beam.table);
  const bool linear = !channels && s.linear_mu;
  const bool skip =
      s.skip_empty && s.method == Method::raymarch && gv.empty_share >= kMinEmptyShareForSkip;
  std::string sites_define;  // IODINE: how many sites and boluses, compiled in (shaders.h says why)
  if (iodine)
    sites_define = "SITES " + std::to_string(sites.size()) + "\n#define BOLUSES " +
                   std::to_string(s.contrast.boluses.size());
  Program& prog = impl_->program(s.method == Method::raymarch ? gl::shaders::kRaymarch
                                 : s.method == Method::slices ? gl::shaders::kSlices
                                                              : gl::shaders::kSeed,
                                 {{skip, "SKIP_EMPTY"},
                                  {linear, "LINEAR_MU"},
                                  {channels, "CHANNELS"},
                                  {iodine, "IODINE"},
                                  {iodine, sites_define.c_str()}});
  Target& tgt = seed       ? impl_->target(impl_->byte_target, cols, rows, GL_RGBA8)
                : channels ? impl_->target(impl_->channel_target, cols, rows, GL_RGBA32F)
                           : impl_->target(impl_->float_target, cols, rows, GL_R32F);
  glBindFramebuffer(GL_FRAMEBUFFER, tgt.fbo);
  glViewport(0, 0, cols, rows);
  glBindVertexArray(impl_->vao);
  glFinish();
  const auto t = Clock::now();

  if (s.method == Method::raymarch) {
    glDisable(GL_BLEND);
    impl_->set_common(prog, gv, p, s.attenuation, linear);
    glUniform1f(prog["u_step"], float(r.step));
    // Groups of samples no longer than a brick, so a group's points stay within one brick of
    // its midpoint (the grid is dilated by one brick).
    glUniform1i(prog["u_group"], std::max(1, int(kBrick / r.step)));
    if (channels) {
      const MaterialModel& m = s.beam.materials;
      glUniform3f(prog["u_mat"], float(m.rho_tissue), float(m.rho_bone), float(1.0 / m.hu_bone));
    }
    if (iodine) impl_->set_iodine(prog, gv, s.contrast, sites);
    glDrawArrays(GL_TRIANGLES, 0, 3);
    if (channels) {  // the spectral sum, channels -> p
      Program& sum = impl_->program(gl::shaders::kSpectral, {});
      Target& out = impl_->target(impl_->float_target, cols, rows, GL_R32F);
      glBindFramebuffer(GL_FRAMEBUFFER, out.fbo);
      glUseProgram(sum.id);
      glActiveTexture(GL_TEXTURE0);
      glBindTexture(GL_TEXTURE_2D, tgt.tex);
      glActiveTexture(GL_TEXTURE1);
      glBindTexture(GL_TEXTURE_1D, impl_->bins);
      glUniform1i(sum["u_channels"], 0);
      glUniform1i(sum["u_bins"], 1);
      glUniform1i(sum["u_nbins"], GLint(s.beam.table->mu_rho().size()));
      glDrawArrays(GL_TRIANGLES, 0, 3);
    }
  } else {
    const auto stack = detail::slice_stack(g, p, seed ? 1.0 : r.step);  // the axis nearest the beam
    const int axis = stack.axis;
    const int na = g.dims[axis];
    const double src_a = g.lps_to_index(p.source)[axis];
    double spacing;
    int planes;
    if (seed) {
      // Section 3.3: interpolate extra slices on the fly where voxels are elongated along the
      // stack axis, so each slice stands for about one in-plane voxel of thickness.
      const double inplane = std::min(g.spacing[(axis + 1) % 3], g.spacing[(axis + 2) % 3]);
      const int sub = std::max(1, int(std::lround(g.spacing[axis] / inplane)));
      planes = na * sub;
      spacing = 1.0 / sub;
      r.step = spacing;
    } else {
      planes = stack.planes;
      spacing = stack.spacing;
      r.step = spacing;
    }
    // Back to front, as the paper draws: the first plane is the one farthest from the source.
    // seed's planes are the slices (voxel centres); slices' planes lie between them (see
    // detail::slice_stack), from face to face.
    const bool far_is_high = src_a < 0.5 * (na - 1);
    const double lo = seed ? -0.5 + 0.5 * spacing : -0.5;
    const double first = far_is_high ? lo + (planes - 1) * spacing : lo;
    impl_->set_common(prog, gv, p, s.attenuation, linear);
    glUniform1i(prog["u_axis"], axis);
    glUniform1f(prog["u_first"], float(first));
    glUniform1f(prog["u_spacing"], float(far_is_high ? -spacing : spacing));
    glEnable(GL_BLEND);
    if (seed) {
      glUniform1i(prog["u_planes"], planes);
      glUniform1f(prog["u_dd_mm"], float(g.spacing[axis] * spacing));
      glClearColor(1, 1, 1, 1);
      glClear(GL_COLOR_BUFFER_BIT);
      glBlendFunc(GL_ONE, GL_SRC_ALPHA);
      glDrawArraysInstanced(GL_TRIANGLES, 0, 3, (planes + 1) / 2);
    } else {
      glClearColor(0, 0, 0, 0);
      glClear(GL_COLOR_BUFFER_BIT);
      glBlendFunc(GL_ONE, GL_ONE);
      glDrawArraysInstanced(GL_TRIANGLES, 0, 3, planes);
    }
    glDisable(GL_BLEND);
    r.slice_axis = axis;
    r.slice_count = planes;
  }
  glFinish();
  r.render_ms = ms_since(t);
  check_gl(to_string(s.method));

  const auto tr = Clock::now();
  r.line_integral = Image(cols, rows);
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  if (seed) {
    auto& rgba = impl_->readback_rgba;
    rgba.resize(std::size_t(cols) * rows * 4);
    glReadPixels(0, 0, cols, rows, GL_RGBA, GL_UNSIGNED_BYTE, rgba.data());
    // An 8-bit framebuffer cannot hold less than 1/255: a black pixel means "at least
    // ln(510)", the method's saturation (reported by its error, not hidden).
    for (std::size_t k = 0; k < r.line_integral.px.size(); ++k)
      r.line_integral.px[k] = -std::log(std::max(rgba[4 * k] / 255.0, 0.5 / 255.0));
  } else {
    auto& px = impl_->readback_f;
    px.resize(std::size_t(cols) * rows);
    glReadPixels(0, 0, cols, rows, GL_RED, GL_FLOAT, px.data());
    std::copy(px.begin(), px.end(), r.line_integral.px.begin());
  }
  r.readback_ms = ms_since(tr);
  check_gl("read-back");
  return r;
}

}  // namespace fluoro
