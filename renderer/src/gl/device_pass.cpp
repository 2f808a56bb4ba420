#include "device_pass.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "shaders.h"

namespace fluoro::gl {
namespace {

// Joints that turn by more than this are cut at; gentler ones are integrated across.
constexpr double kSplitTurnDeg = 20;
// The shader's Frame: 8 dvec4 a segment (device_pass.h).
constexpr std::size_t kFrameDoubles = 32;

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
  glGenBuffers(1, &frames_ssbo_);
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
  glDeleteBuffers(1, &frames_ssbo_);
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
  return programs.get(shaders::kDevices, {{footprint, "FOOTPRINT"}, {channels, "CHANNELS"}},
                      shaders::kDeviceVertex);
}

bool DevicePass::prepare(const Projection& p) {
  quads_.clear();
  const std::size_t n = cut_.segments.size();
  frames_.assign(n * kFrameDoubles, 0.0);
  const int cols = p.detector.cols, rows = p.detector.rows;
  const auto m = p.matrix();
  auto project = [&](glm::dvec3 x) {
    const double w = m[8] * x.x + m[9] * x.y + m[10] * x.z + m[11];
    return glm::dvec2((m[0] * x.x + m[1] * x.y + m[2] * x.z + m[3]) / w,
                      (m[4] * x.x + m[5] * x.y + m[6] * x.z + m[7]) / w);
  };
  // Per segment: the box's axis (columns when the device crosses rows more steeply: the
  // shader's lines then run along v), the Gauss points of a box piece off the shadows (2, or 3
  // where the segment's image runs more than 20 degrees off the box's axis: its edges then
  // cross the tent's kink and ends inside the box), and its rims' shadows along the box's
  // axis, [min, max] of plane 0, then of plane 1, outer then inner radius.
  std::vector<char> across(n), plain(n), bounded(n, 1);
  for (std::size_t k = 0; k < n; ++k) {
    const detail::DeviceSegment& s = cut_.segments[k];
    across[k] = std::abs(glm::dot(s.axis, p.u)) >= std::abs(glm::dot(s.axis, p.v));
    const glm::dvec2 er = across[k] ? glm::dvec2(1, 0) : glm::dvec2(0, 1);
    const glm::dvec2 d = project(s.p1()) - project(s.p0);
    plain[k] =
        std::abs(d.x * er.y + d.y * er.x) > std::tan(20 * M_PI / 180) * std::abs(glm::dot(d, er))
            ? 3
            : 2;
    double* f = &frames_[k * kFrameDoubles];
    for (int ring = 0; ring < 2; ++ring)
      for (int plane = 0; plane < 2; ++plane) {
        const double r = ring == 0 ? s.r_out : s.r_in;
        const auto e = r > 0 ? detail::rim_extent(s, plane, r, m, er)
                             : std::optional<std::pair<double, double>>(std::pair(0.0, 0.0));
        if (!e) bounded[k] = 0;
        f[4 * ring + 2 * plane] = e ? e->first : -1e30;
        f[4 * ring + 2 * plane + 1] = e ? e->second : 1e30;
      }
    if (!bounded[k])  // near or behind the source: every line may cross a rim
      for (int i = 0; i < 8; ++i) f[i] = i % 2 ? 1e30 : -1e30;
    // Where each rim touches the cylinder's edges, along the box's axis (f[20..27], as f[0..7]).
    for (int ring = 0; ring < 2; ++ring)
      for (int plane = 0; plane < 2; ++plane) {
        const double r = ring == 0 ? s.r_out : s.r_in;
        const auto t = bounded[k] && r > 0 ? detail::rim_contacts(s, plane, r, m, er, p.source)
                                           : std::pair(1e30, 1e30);
        f[20 + 4 * ring + 2 * plane] = t.first;
        f[20 + 4 * ring + 2 * plane + 1] = t.second;
      }
  }
  // One count of Gauss points a tube (its largest), so that it never differs at a joint.
  for (std::size_t k = 0, first = 0; k < n; ++k) {
    if (cut_.segments[k].cap0) first = k;
    if (cut_.segments[k].cap1) {
      const char most = *std::max_element(plain.begin() + long(first), plain.begin() + long(k) + 1);
      std::fill(plain.begin() + long(first), plain.begin() + long(k) + 1, most);
    }
  }
  // The planes cut at: the caps, joints that turn by more than kSplitTurnDeg, and joints where
  // the box's axis changes. Across another joint the two segments take the
  // same Gauss points (each cuts at the same planes: the nearest cut one before the joint and
  // after it), so what one segment's quadrature misses of the step there the other's takes, up
  // to the crease of a bend (measured: tests/renderer/test_devices.cpp).
  const double turn = std::tan(0.5 * kSplitTurnDeg * M_PI / 180);
  std::vector<char> cut0(n), cut1(n);
  for (std::size_t k = 0; k < n; ++k) {
    const detail::DeviceSegment& s = cut_.segments[k];
    auto differs = [&](std::size_t j) { return across[k] != across[j]; };
    cut0[k] = s.cap0 || s.tan0 > turn || differs(k - 1) || !bounded[k] || !bounded[k - 1];
    cut1[k] = s.cap1 || s.tan1 > turn || differs(k + 1) || !bounded[k] || !bounded[k + 1];
  }
  // The box's cuts: the shadows of the nearest cut plane at or before plane 0 (through the
  // segments before, forward) and at or after plane 1 (backward), for each radius.
  // The contacts likewise (f[20..27] become the cut planes' contacts).
  for (std::size_t k = 0; k < n; ++k) {
    double* f = &frames_[k * kFrameDoubles];
    const double* before = cut0[k] ? f : &frames_[(k - 1) * kFrameDoubles];
    for (int ring = 0; ring < 2; ++ring)
      for (int i = 0; i < 2; ++i) {
        f[8 + 4 * ring + i] = cut0[k] ? f[4 * ring + i] : before[8 + 4 * ring + i];
        if (!cut0[k]) f[20 + 4 * ring + i] = before[20 + 4 * ring + i];
      }
    f[28] = cut0[k] ? double(k) : before[28];
  }
  for (std::size_t k = n; k-- > 0;) {
    double* f = &frames_[k * kFrameDoubles];
    const double* after = cut1[k] ? f : &frames_[(k + 1) * kFrameDoubles];
    for (int ring = 0; ring < 2; ++ring)
      for (int i = 2; i < 4; ++i) {
        f[8 + 4 * ring + i] = cut1[k] ? f[4 * ring + i] : after[8 + 4 * ring + i];
        if (!cut1[k]) f[20 + 4 * ring + i] = after[20 + 4 * ring + i];
      }
    f[29] = cut1[k] ? double(k) : after[29];
    f[16] = across[k] ? 1 : 0;
    f[17] = (cut0[k] ? 1 : 0) + (cut1[k] ? 2 : 0);
    f[18] = plain[k];
    // Gauss points across: 5 under a pixel in radius, 4 above (the outer radius for a wall).
    const double depth = glm::dot(cut_.segments[k].p0 - p.source, p.d);
    const double pitch = std::min(p.detector.width_mm / cols, p.detector.height_mm / rows);
    f[19] = cut_.segments[k].r_out * p.sid_mm / std::max(depth, 1e-9) < pitch ? 5 : 4;
  }
  const double lo_x = -0.5, lo_y = -0.5, hi_x = cols - 0.5, hi_y = rows - 0.5;
  glm::dvec2 bmin(1e300), bmax(-1e300);
  for (std::size_t k = 0; k < n; ++k) {
    const detail::DeviceSegment& s = cut_.segments[k];
    glm::dvec2 c[4];
    if (!bounded[k]) {
      c[0] = {lo_x, lo_y}, c[1] = {hi_x, lo_y}, c[2] = {lo_x, hi_y}, c[3] = {hi_x, hi_y};
    } else {
      // The hull of the outer rims' images in the frame of the projected axis, widened by the
      // footprint's reach (half a pixel along the box, one across) in each direction: the
      // pixels whose footprint can meet the segment, and no others.
      const glm::dvec2 er = across[k] ? glm::dvec2(1, 0) : glm::dvec2(0, 1), es(er.y, er.x);
      glm::dvec2 e = project(s.p1()) - project(s.p0);
      const double len = glm::length(e);
      e = len > 1e-9 ? e / len : glm::dvec2(1, 0);
      const glm::dvec2 nn(-e.y, e.x);
      double lo[2] = {1e300, 1e300}, hi[2] = {-1e300, -1e300};
      for (int side = 0; side < 2; ++side)
        for (int plane = 0; plane < 2; ++plane) {
          const auto x = detail::rim_extent(s, plane, s.r_out, m, side == 0 ? e : nn);
          lo[side] = std::min(lo[side], x->first);
          hi[side] = std::max(hi[side], x->second);
        }
      const double reach_e = 0.5 * std::abs(glm::dot(er, e)) + std::abs(glm::dot(es, e)) + 1e-3;
      const double reach_n = 0.5 * std::abs(glm::dot(er, nn)) + std::abs(glm::dot(es, nn)) + 1e-3;
      const double e0 = lo[0] - reach_e, e1 = hi[0] + reach_e;
      const double n0 = lo[1] - reach_n, n1 = hi[1] + reach_n;
      c[0] = e0 * e + n0 * nn, c[1] = e0 * e + n1 * nn, c[2] = e1 * e + n0 * nn,
      c[3] = e1 * e + n1 * nn;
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
  glBindBuffer(GL_SHADER_STORAGE_BUFFER, frames_ssbo_);
  glBufferData(GL_SHADER_STORAGE_BUFFER, GLsizeiptr(frames_.size() * sizeof(double)),
               frames_.data(), GL_STREAM_DRAW);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, frames_ssbo_);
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
