#include "device_pass.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "shaders.h"

namespace fluoro::gl {
namespace {

bool same_slots(const std::vector<detail::DeviceSlot>& a,
                const std::vector<detail::DeviceSlot>& b) {
  if (a.size() != b.size()) return false;
  for (std::size_t k = 0; k < a.size(); ++k)
    if (a[k].material != b[k].material || a[k].density_g_cm3 != b[k].density_g_cm3) return false;
  return true;
}

}  // namespace

DevicePass::DevicePass() {
  glGenBuffers(1, &ssbo_);
  glGenBuffers(1, &vbo_);
  glGenVertexArrays(1, &vao_);
  glBindVertexArray(vao_);
  glEnableVertexAttribArray(0);  // pixel position
  glVertexAttribFormat(0, 2, GL_FLOAT, GL_FALSE, 0);
  glVertexAttribBinding(0, 0);
  glEnableVertexAttribArray(1);  // segment index
  glVertexAttribIFormat(1, 1, GL_INT, GLuint(offsetof(Vertex, seg)));
  glVertexAttribBinding(1, 0);
  glBindVertexBuffer(0, vbo_, 0, sizeof(Vertex));
  glBindVertexArray(0);
  check_gl("device pass set-up");
}

DevicePass::~DevicePass() {
  glDeleteBuffers(1, &ssbo_);
  glDeleteBuffers(1, &vbo_);
  glDeleteVertexArrays(1, &vao_);
  glDeleteTextures(1, &bins_tex_);
}

void DevicePass::use(const std::shared_ptr<const DeviceScene>& scene) {
  if (scene == scene_) return;
  detail::DeviceSegments cut = detail::cut(*scene);  // throws before anything changes
  std::vector<double> data;
  data.reserve(cut.segments.size() * 16);
  for (const detail::DeviceSegment& s : cut.segments) {
    data.insert(data.end(),
                {s.p0.x, s.p0.y, s.p0.z, s.r_out, s.axis.x, s.axis.y, s.axis.z, s.r_in, s.n0.x,
                 s.n0.y, s.n0.z, s.length, s.n1.x, s.n1.y, s.n1.z, double(s.slot)});
  }
  glBindBuffer(GL_SHADER_STORAGE_BUFFER, ssbo_);
  glBufferData(GL_SHADER_STORAGE_BUFFER, GLsizeiptr(data.size() * sizeof(double)), data.data(),
               GL_STATIC_DRAW);
  check_gl("device upload");
  // Slots that stay the same keep their tables (a device moving changes points only).
  if (!same_slots(cut.slots, cut_.slots)) {
    bins_for_.reset();
    mu_kev_ = -1;
  }
  cut_ = std::move(cut);
  scene_ = scene;
}

Program& DevicePass::program(Programs& programs, bool footprint, bool channels) {
  return programs.get(shaders::kDevices,
                      {{footprint, "FOOTPRINT"}, {footprint, "ROWS 2"}, {channels, "CHANNELS"}},
                      shaders::kDeviceVertex);
}

bool DevicePass::prepare(const Projection& p) {
  quads_.clear();
  const int cols = p.detector.cols, rows = p.detector.rows;
  const double pu = p.detector.width_mm / cols, pv = p.detector.height_mm / rows;
  const double pitch = std::min(pu, pv);
  const auto m = p.matrix();
  auto project = [&](glm::dvec3 x) {
    const double w = m[8] * x.x + m[9] * x.y + m[10] * x.z + m[11];
    return glm::dvec2((m[0] * x.x + m[1] * x.y + m[2] * x.z + m[3]) / w,
                      (m[4] * x.x + m[5] * x.y + m[6] * x.z + m[7]) / w);
  };
  const double lo_x = -0.5, lo_y = -0.5, hi_x = cols - 0.5, hi_y = rows - 0.5;
  glm::dvec2 bmin(1e300), bmax(-1e300);
  for (std::size_t k = 0; k < cut_.segments.size(); ++k) {
    const detail::DeviceSegment& s = cut_.segments[k];
    const glm::dvec3 e0 = s.p0 - s.overhang * s.axis, e1 = s.p1() + s.overhang * s.axis;
    const double z = std::min(glm::dot(e0 - p.source, p.d), glm::dot(e1 - p.source, p.d));
    glm::dvec2 c[4];
    if (z <= s.r_out + 1.0) {
      // Near or behind the source a segment's image is unbounded: every pixel may see it.
      c[0] = {lo_x, lo_y}, c[1] = {hi_x, lo_y}, c[2] = {lo_x, hi_y}, c[3] = {hi_x, hi_y};
    } else {
      const glm::dvec2 q0 = project(e0), q1 = project(e1);
      // Projected radius at the nearer end, and the footprint's reach: its tent is a pixel
      // either side across, its box 0.71 px along (a corner), whatever the orientation.
      const double w = s.r_out * p.sid_mm / (z - s.r_out) / pitch + 1.5;
      glm::dvec2 e = q1 - q0;
      const double len = glm::length(e);
      e = len > 1e-9 ? e / len : glm::dvec2(1, 0);
      const glm::dvec2 n(-e.y, e.x);
      const glm::dvec2 a = q0 - w * e, b = q1 + w * e;
      c[0] = a - w * n, c[1] = a + w * n, c[2] = b - w * n, c[3] = b + w * n;
    }
    glm::dvec2 qmin = glm::min(glm::min(c[0], c[1]), glm::min(c[2], c[3]));
    glm::dvec2 qmax = glm::max(glm::max(c[0], c[1]), glm::max(c[2], c[3]));
    if (qmax.x < lo_x || qmax.y < lo_y || qmin.x > hi_x || qmin.y > hi_y) continue;
    bmin = glm::min(bmin, qmin);
    bmax = glm::max(bmax, qmax);
    const GLint seg = GLint(k);
    for (int v : {0, 1, 2, 2, 1, 3}) quads_.push_back({float(c[v].x), float(c[v].y), seg});
  }
  if (quads_.empty()) return false;
  bounds_ = {std::clamp(int(std::ceil(bmin.x)), 0, cols),
             std::clamp(int(std::ceil(bmin.y)), 0, rows),
             std::clamp(int(std::floor(bmax.x)) + 1, 0, cols),
             std::clamp(int(std::floor(bmax.y)) + 1, 0, rows)};
  return bounds_.x < bounds_.z && bounds_.y < bounds_.w;
}

void DevicePass::draw(Program& prog, const Projection& p, const std::vector<float>& slot_values) {
  const int cols = p.detector.cols, rows = p.detector.rows;
  const double pu = p.detector.width_mm / cols, pv = p.detector.height_mm / rows;
  const glm::dvec3 pix0 = p.detector_centre - (0.5 * cols - 0.5) * pu * p.u -
                          (0.5 * rows - 0.5) * pv * p.v;  // the centre of pixel (0, 0)
  auto set3d = [&](const char* name, glm::dvec3 x) { glUniform3d(prog[name], x.x, x.y, x.z); };
  glUseProgram(prog.id);
  glUniform2f(prog["u_size"], float(cols), float(rows));
  set3d("u_dsrc", p.source);
  set3d("u_dpix0", pix0);
  set3d("u_dpu", pu * p.u);
  set3d("u_dpv", pv * p.v);
  std::vector<float> v(kMaxDeviceMaterials, 0.0f);
  std::copy_n(slot_values.begin(), std::min(slot_values.size(), v.size()), v.begin());
  const GLint loc = prog["u_slot_mu[0]"] >= 0 ? prog["u_slot_mu[0]"] : prog["u_slot_rho[0]"];
  glUniform1fv(loc, GLsizei(v.size()), v.data());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, ssbo_);
  glBindVertexArray(vao_);
  glBindBuffer(GL_ARRAY_BUFFER, vbo_);
  glBufferData(GL_ARRAY_BUFFER, GLsizeiptr(quads_.size() * sizeof(Vertex)), quads_.data(),
               GL_STREAM_DRAW);
  glEnable(GL_BLEND);
  glBlendEquation(GL_FUNC_ADD);
  glBlendFunc(GL_ONE, GL_ONE);
  glDrawArrays(GL_TRIANGLES, 0, GLsizei(quads_.size()));
  glDisable(GL_BLEND);
  glBindVertexArray(0);
}

std::vector<float> DevicePass::slot_mu(double kev) const {
  if (kev == mu_kev_) return mu_;
  mu_.clear();
  for (const detail::DeviceSlot& s : cut_.slots)
    mu_.push_back(
        float(mass_attenuation(device_material(s.material), kev) * s.density_g_cm3 / 10.0));
  mu_kev_ = kev;
  return mu_;
}

std::vector<float> DevicePass::slot_density() const {
  std::vector<float> rho;
  for (const detail::DeviceSlot& s : cut_.slots) rho.push_back(float(s.density_g_cm3));
  return rho;
}

GLuint DevicePass::bins(const std::shared_ptr<const SpectralTable>& table) {
  if (bins_tex_ && table == bins_for_) return bins_tex_;
  const std::size_t n = table->mu_rho().size();
  std::vector<float> texels(n * 8, 0.0f);
  for (std::size_t k = 0; k < n; ++k)
    for (std::size_t s = 0; s < cut_.slots.size(); ++s) {
      const std::string& name = cut_.slots[s].material;
      texels[k * 8 + s] =
          name == kLumenIodine
              ? float(table->mu_rho()[k][std::size_t(Material::iodine)])
              : float(mass_attenuation(device_material(name), table->spectrum().kev[k]));
    }
  if (!bins_tex_) glGenTextures(1, &bins_tex_);
  glBindTexture(GL_TEXTURE_1D, bins_tex_);
  glTexImage1D(GL_TEXTURE_1D, 0, GL_RGBA32F, GLsizei(2 * n), 0, GL_RGBA, GL_FLOAT, texels.data());
  glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
  glTexParameteri(GL_TEXTURE_1D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
  check_gl("device spectral table");
  bins_for_ = table;
  return bins_tex_;
}

}  // namespace fluoro::gl
