// The Renderer: owns the GL context and every GL object made in it (so, like the Renderer, all
// of it belongs to the one thread that constructed it), the resident volumes and the previous
// frame. render() reads validate -> cached -> resampled -> pass -> read back; the GL work lives
// in program, targets, tables, volume_textures, contrast_textures and the pass_*.cpp files,
// the GL-free grids and resampling in ../brick_grid.cpp and ../resample.cpp.
// Sections:
//   (top) ........ the context, Impl and its caches
//   Volumes ...... add, begin and step an upload, remove
//   Contrast ..... vessels and bolus sites on a volume
//   Rendering .... render (whole or a band), validate, the pass, read_back
#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <optional>
#include <stdexcept>

#include <epoxy/gl.h>

#include "contrast_textures.h"
#include "cpu_slices.h"
#include "device_pass.h"
#include "egl_context.h"
#include "fluoro/renderer/reference.h"
#include "fluoro/renderer/renderer.h"
#include "passes.h"
#include "program.h"
#include "resample.h"
#include "tables.h"
#include "targets.h"
#include "volume_textures.h"

namespace fluoro {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

// Below this share of air bricks the per-group test costs more than it saves (measured: the
// head CT, which fills its box, ran 0.83x with skipping at 1280x960; docs/BENCHMARKS.md).
constexpr double kMinEmptyShareForSkip = 0.3;

bool step_in_range(double step) { return std::isfinite(step) && step >= 0.01 && step <= 64.0; }

}  // namespace

struct Renderer::Impl {
  gl::EglContext ctx;  // first: every member below is a GL object of this context
  GLint max_3d = 0;
  gl::HuLut lut;
  gl::SpectralBins bins;
  gl::Programs programs;
  gl::Target float_target{GL_R32F}, byte_target{GL_RGBA8}, channel_target{GL_RGBA32F};
  gl::DevicePass devices;
  gl::Target device_mu{GL_R32F}, device_slots{GL_RGBA32F, 2};
  gl::Readback readback;
  GLuint vao = 0;
  std::map<int, gl::GpuVolume> volumes;
  int next_id = 1;
  struct Last {
    int volume = 0;
    Projection projection;
    RenderSettings settings;
    RenderResult result;
  };
  std::optional<Last> last;  // the previous frame, for RenderSettings::reuse_unchanged
  struct MovedDevices {      // the devices where the motion of the frame carries them
    std::shared_ptr<const DeviceScene> base, scene;
    Motion motion;
  } moved;

  // The scene where the motion carries it (moved_by), remade when either changes.
  std::shared_ptr<const DeviceScene> moved_devices(const std::shared_ptr<const DeviceScene>& base,
                                                   const Motion& m) {
    if (moved.base != base || !(moved.motion == m))
      moved = {base, std::make_shared<DeviceScene>(moved_by(*base, m)), m};
    return moved.scene;
  }

  Impl() {
    glGetIntegerv(GL_MAX_3D_TEXTURE_SIZE, &max_3d);
    glGenVertexArrays(1, &vao);
    gl::check_gl("renderer set-up");
  }

  ~Impl() {
    for (auto& [id, v] : volumes) gl::delete_textures(v);
    glDeleteVertexArrays(1, &vao);
  }

  gl::GpuVolume& volume(int id) {
    auto it = volumes.find(id);
    if (it == volumes.end())
      throw InvalidSetting("volume", "no volume with id " + std::to_string(id));
    return it->second;
  }

  // A frame that shows the volume differently may not be reused.
  void forget_frames_of(int id) {
    if (last && last->volume == id) last.reset();
  }

  gl::Frame validate(int id, const Projection& p, const RenderSettings& s);
  std::optional<RenderResult> cached(int id, const Projection& p, const RenderSettings& s) const;
  RenderResult resampled(const gl::Frame& f, const Projection& p, const RenderSettings& s);
  RenderResult cast(const gl::Frame& f, const Projection& rays, const Projection& p,
                    const RenderSettings& s);
  void pass(const gl::Frame& f, const Projection& rays, const Projection& p,
            const RenderSettings& s, RenderResult& r);
  void read_back(const gl::Frame& f, const Projection& p, RenderResult& r);
  void add_devices(const Projection& p, const RenderSettings& s, RowBand band, RenderResult& r);
};

Renderer::Renderer() : impl_(std::make_unique<Impl>()) {}
Renderer::~Renderer() = default;

std::string Renderer::gl_renderer() const { return impl_->ctx.renderer(); }
std::string Renderer::gl_version() const { return impl_->ctx.version(); }
std::string Renderer::egl_platform() const { return impl_->ctx.platform(); }

// ---- Volumes ----------------------------------------------------------------------------------

int Renderer::add_volume(const std::shared_ptr<const Volume>& v, TextureFormat format) {
  const int id = begin_volume(v, format);
  try {
    while (!upload_step(id)) {
    }
  } catch (...) {
    remove_volume(id);
    throw;
  }
  return id;
}

int Renderer::begin_volume(const std::shared_ptr<const Volume>& v, TextureFormat format) {
  if (!v || v->hu.size() != v->grid.voxel_count())
    throw std::invalid_argument("volume data does not match its dims");
  v->grid.validate();
  const glm::ivec3 n = v->grid.dims;
  if (n.x > impl_->max_3d || n.y > impl_->max_3d || n.z > impl_->max_3d)
    throw std::runtime_error(v->name + ": " + std::to_string(n.x) + "x" + std::to_string(n.y) +
                             "x" + std::to_string(n.z) + " exceeds the GPU's 3D texture limit of " +
                             std::to_string(impl_->max_3d) + " per axis");
  gl::GpuVolume gv = gl::allocate_volume(v, format);
  const int id = impl_->next_id++;
  impl_->volumes[id] = std::move(gv);
  return id;
}

bool Renderer::upload_step(int id, std::size_t max_bytes) {
  gl::GpuVolume& gv = impl_->volume(id);
  return gv.complete || gl::upload_slab(gv, max_bytes);
}

void Renderer::remove_volume(int id) {
  gl::delete_textures(impl_->volume(id));
  impl_->volumes.erase(id);
  impl_->forget_frames_of(id);
}

int Renderer::max_texture_3d() const { return impl_->max_3d; }

std::size_t Renderer::gpu_bytes(int id) const {
  const gl::GpuVolume& gv = impl_->volume(id);
  return gv.bytes + gv.contrast_bytes;
}

std::vector<int> Renderer::volume_ids() const {
  std::vector<int> ids;
  for (const auto& [id, v] : impl_->volumes) ids.push_back(id);
  return ids;
}

// ---- Contrast ---------------------------------------------------------------------------------

void Renderer::set_vessels(int volume_id, const VesselMap& map) {
  gl::GpuVolume& gv = impl_->volume(volume_id);
  const VolumeGrid& g = gv.host->grid;
  // The grids' geometry is the caller's to check (within its tolerance); the voxels must match.
  if (map.grid.dims != g.dims || map.label.size() != g.voxel_count())
    throw std::invalid_argument("labels: the vessel map's grid is not the volume's");
  gl::set_vessel_textures(gv, map);
  impl_->forget_frames_of(volume_id);
}

bool Renderer::has_vessels(int volume_id) const {
  return impl_->volume(volume_id).vessel_bricks != 0;
}

int Renderer::add_bolus_site(int volume_id, const std::vector<float>& distance_mm) {
  gl::GpuVolume& gv = impl_->volume(volume_id);
  const VolumeGrid& g = gv.host->grid;
  if (!gv.vessel_bricks)
    throw std::invalid_argument("volume " + std::to_string(volume_id) + " has no vessels");
  if (distance_mm.size() != g.voxel_count())
    throw std::invalid_argument("distance field: " + std::to_string(distance_mm.size()) +
                                " voxels for a grid of " + std::to_string(g.voxel_count()));
  if (gv.sites.size() >= std::size_t(kMaxBolusSites))
    throw std::invalid_argument("at most " + std::to_string(kMaxBolusSites) +
                                " injection sites per volume at a time");
  return gl::add_site_texture(gv, distance_mm);
}

void Renderer::remove_bolus_site(int volume_id, int site) {
  if (!gl::remove_site_texture(impl_->volume(volume_id), site))
    throw std::invalid_argument("no injection site " + std::to_string(site));
  impl_->forget_frames_of(volume_id);
}

// ---- Rendering --------------------------------------------------------------------------------

RenderResult Renderer::render(int volume_id, const Projection& p, const RenderSettings& s) {
  return render(volume_id, p, s, RowBand{});
}

bool renders_in_bands(const RenderSettings& s) {
  const bool gpu =
      s.method == Method::raymarch || s.method == Method::slices || s.method == Method::seed;
  const bool late_devices = s.beam.table && s.devices.scene && !s.devices.scene->tubes.empty();
  return gpu && !(s.rays_per_voxel > 0.0) && !late_devices;
}

namespace {

// The band as a scissor rectangle over everything the frame draws, clears and reads, so that
// a band costs its share of the rows (llvmpipe bins by tile and skips the tiles outside).
class ScissorRows {
 public:
  ScissorRows(const RowBand& b, int cols) : on_(!b.all()) {
    if (!on_) return;
    glEnable(GL_SCISSOR_TEST);
    glScissor(0, b.first, cols, b.count);
  }
  ~ScissorRows() {
    if (on_) glDisable(GL_SCISSOR_TEST);
  }
  ScissorRows(const ScissorRows&) = delete;
  ScissorRows& operator=(const ScissorRows&) = delete;

 private:
  bool on_;
};

}  // namespace

RenderResult Renderer::render(int volume_id, const Projection& p, const RenderSettings& s,
                              RowBand rows) {
  gl::Frame f = impl_->validate(volume_id, p, s);
  if (!rows.all()) {
    if (!renders_in_bands(s))
      throw InvalidSetting("rows",
                           "rows: a band of rows needs raymarch, slices or seed with one "
                           "ray per pixel (and no devices with a polychromatic beam)");
    if (rows.first < 0 || rows.count < 1 || rows.first > p.detector.rows - rows.count)
      throw InvalidSetting("rows", "rows: the band " + std::to_string(rows.first) + "+" +
                                       std::to_string(rows.count) + " is outside the detector's " +
                                       std::to_string(p.detector.rows) + " rows");
    f.band = rows;
  }
  if (auto reused = impl_->cached(volume_id, p, s)) return *reused;  // a band of it too
  const ScissorRows scissor(rows, p.detector.cols);
  RenderResult r = impl_->resampled(f, p, s);
  if (s.reuse_unchanged && rows.all()) impl_->last = Impl::Last{volume_id, p, s, r};
  return r;
}

// Every precondition of a frame, in the order the messages have always been given (a client
// with several faults sees the same first one).
gl::Frame Renderer::Impl::validate(int id, const Projection& p, const RenderSettings& s) {
  if (s.rays_per_voxel > 0.0 && (!std::isfinite(s.rays_per_voxel) || s.rays_per_voxel > 16.0))
    throw InvalidSetting("rays_per_voxel", "rays-per-voxel must be in (0, 16]");
  if (s.refine_tolerance != 0.0 && !(s.refine_tolerance > 0.0 && s.refine_tolerance <= 0.1))
    throw InvalidSetting("refine_tolerance", "refine-tolerance must be in (0, 0.1] (0: off)");
  if (s.refine_tolerance > 0.0 && s.method != Method::cpu_slices)
    throw InvalidSetting("refine_tolerance", "refine-tolerance needs slices-cpu (got " +
                                                 std::string(to_string(s.method)) + ")");
  gl::Frame f;
  const gl::GpuVolume& gv = volume(id);
  f.gv = &gv;
  if (!gv.complete)
    throw InvalidSetting("volume", "volume " + std::to_string(id) + " is still uploading");
  try {
    fluoro::validate(p.detector);
  } catch (const std::invalid_argument& e) {
    throw InvalidSetting("detector", e.what());
  }
  f.motion = s.motion.active();
  f.breath = s.motion.breathing();
  f.beat = s.motion.beating();
  if (f.motion) {
    fluoro::validate(s.motion);
    if (s.method == Method::siddon)
      throw InvalidSetting("method",
                           "method: siddon integrates the voxels as they lie and cannot follow "
                           "motion; use raymarch, slices or slices-cpu");
    // In index space the field's slope grows by the voxels' anisotropy at most.
    const VolumeGrid& g = gv.host->grid;
    const double lo = std::min({g.spacing.x, g.spacing.y, g.spacing.z}),
                 hi = std::max({g.spacing.x, g.spacing.y, g.spacing.z});
    f.lipschitz = s.motion.lipschitz() * hi / lo;
    f.pad_voxels = s.motion.max_displacement_mm() / lo;
  }
  f.devices = s.devices.scene && !s.devices.scene->tubes.empty();
  if (f.devices) {  // validated once per scene
    if (!f.motion) {
      devices.use(s.devices.scene);
    } else {
      // A device at the bend rule's limit may break it once the motion bends it further: it
      // is then drawn where the CT frame has it rather than failing every frame.
      try {
        devices.use(moved_devices(s.devices.scene, s.motion));
      } catch (const InvalidSetting&) {
        devices.use(s.devices.scene);
      }
    }
  }
  // The CPU methods read neither the beam nor the contrast.
  if (s.method == Method::siddon) return f;
  f.step = s.step > 0 ? s.step : default_step(s.method);
  if (s.method != Method::seed && !step_in_range(f.step))
    throw InvalidSetting("step", "step must be between 0.01 and 64 voxels");
  if (s.method == Method::cpu_slices) return f;
  f.seed = s.method == Method::seed;
  f.channels = bool(s.beam.table);
  f.iodine = !s.contrast.boluses.empty();
  if (f.channels && s.method != Method::raymarch)
    throw InvalidSetting("method", "method: a polychromatic beam renders with raymarch only (got " +
                                       std::string(to_string(s.method)) + ")");
  if (f.iodine && !f.channels)
    throw InvalidSetting("contrast", "contrast: iodine needs a beam table (RenderSettings::beam)");
  if (f.iodine) {
    if (!gv.vessel_bricks)
      throw InvalidSetting("contrast",
                           "contrast: volume " + std::to_string(id) + " has no vessels");
    if (s.contrast.boluses.size() > std::size_t(kMaxBoluses))
      throw InvalidSetting(
          "contrast", "contrast: at most " + std::to_string(kMaxBoluses) + " boluses per frame");
    for (const IodineBolus& b : s.contrast.boluses) {
      if (!gv.sites.count(b.site))
        throw InvalidSetting("contrast", "contrast: no injection site " + std::to_string(b.site));
      if (std::find(f.sites.begin(), f.sites.end(), b.site) == f.sites.end())
        f.sites.push_back(b.site);
    }
    if (f.sites.size() > std::size_t(kMaxBolusSites))
      throw InvalidSetting(
          "contrast", "contrast: at most " + std::to_string(kMaxBolusSites) + " sites per frame");
  }
  if (f.channels) {
    const std::size_t n = s.beam.table->mu_rho().size();
    if (n == 0 || n > kMaxSpectralBins)
      throw InvalidSetting("beam", "beam: " + std::to_string(n) + " energy bins; 1 to " +
                                       std::to_string(kMaxSpectralBins) + " are supported");
  }
  f.linear = !f.channels && s.linear_mu;
  f.skip = s.skip_empty && s.method == Method::raymarch && gv.empty_share >= kMinEmptyShareForSkip;
  return f;
}

std::optional<RenderResult> Renderer::Impl::cached(int id, const Projection& p,
                                                   const RenderSettings& s) const {
  if (!s.reuse_unchanged || !last || last->volume != id || !(last->projection == p) ||
      !(last->settings == s))
    return std::nullopt;
  RenderResult r = last->result;
  r.reused = true;
  r.render_ms = r.readback_ms = 0.0;
  return r;
}

// RenderSettings::rays_per_voxel: fewer rays than pixels where the volume holds no more detail,
// resampled onto the detector (the resampling counts as render time).
RenderResult Renderer::Impl::resampled(const gl::Frame& f, const Projection& p,
                                       const RenderSettings& s) {
  Projection rays = p;
  if (s.rays_per_voxel > 0.0) {
    const glm::ivec2 n = detail::ray_grid(f.gv->host->grid, p, s.rays_per_voxel);
    rays.detector.cols = n.x;
    rays.detector.rows = n.y;
  }
  RenderResult r = cast(f, rays, p, s);
  if (r.line_integral.cols != p.detector.cols || r.line_integral.rows != p.detector.rows) {
    const auto t = Clock::now();
    r.line_integral = detail::upsample(r.line_integral, p.detector.cols, p.detector.rows);
    r.render_ms += ms_since(t);
  }
  // With a beam's channels the devices joined the spectral sum; otherwise mu l adds.
  if (f.devices && !f.channels) add_devices(p, s, f.band, r);
  return r;
}

// The device pass on its own target at the detector's pixels, read back over the pixels it
// covers and added to the line integrals (Beer-Lambert: the exponents add).
void Renderer::Impl::add_devices(const Projection& p, const RenderSettings& s, RowBand band,
                                 RenderResult& r) {
  gl::Program& prog = devices.program(programs, s.devices.footprint, false);
  // A model given as mu_water alone names no energy: water's 0.0206 /mm is 60 keV's.
  const std::vector<float> mu =
      devices.slot_mu(s.attenuation.kev() > 0 ? s.attenuation.kev() : 60.0);
  const auto t = Clock::now();
  if (!devices.prepare(p)) return;
  const int cols = p.detector.cols, rows = p.detector.rows;
  device_mu.bind(cols, rows);
  glClearColor(0, 0, 0, 0);
  glClear(GL_COLOR_BUFFER_BIT);
  devices.draw(prog, p, mu);
  glm::ivec4 b = devices.bounds();
  if (!band.all()) {  // the scissor kept the rest of the target as it was: not ours to read
    b.y = std::max(b.y, band.first);
    b.w = std::min(b.w, band.first + band.count);
    if (b.w <= b.y) return;
  }
  std::vector<float> px(std::size_t(b.z - b.x) * (b.w - b.y));
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  glReadPixels(b.x, b.y, b.z - b.x, b.w - b.y, GL_RED, GL_FLOAT, px.data());
  gl::check_gl("devices");
  for (int j = b.y; j < b.w; ++j)
    for (int i = b.x; i < b.z; ++i)
      r.line_integral.at(i, j) += px[std::size_t(j - b.y) * (b.z - b.x) + (i - b.x)];
  r.render_ms += ms_since(t);
}

// One ray per pixel of `rays`' detector (p's, or coarser): on the CPU, or a GPU pass and its
// read-back. A beam's channels with devices come back at p's pixels, the rest at the rays'.
RenderResult Renderer::Impl::cast(const gl::Frame& f, const Projection& rays,
                                  const Projection& full, const RenderSettings& s) {
  const Projection& p = rays;
  RenderResult r;
  r.ray_cols = p.detector.cols;
  r.ray_rows = p.detector.rows;
  const Volume& host = *f.gv->host;
  if (s.method == Method::siddon) {
    const auto t = Clock::now();
    r.line_integral = render_siddon(host, p, s.attenuation);
    r.render_ms = ms_since(t);
    return r;
  }
  if (s.method == Method::cpu_slices) {
    const auto stack = detail::slice_stack(host.grid, p, f.step);
    const auto t = Clock::now();
    const Motion* motion = f.motion ? &s.motion : nullptr;
    r.line_integral = s.refine_tolerance > 0.0
                          ? detail::render_cpu_slices_refined(host, p, s.attenuation, stack, motion,
                                                              s.refine_tolerance, &r.cast_share)
                          : detail::render_cpu_slices(host, p, s.attenuation, stack, motion);
    r.render_ms = ms_since(t);
    r.step = stack.spacing;
    r.slice_axis = stack.axis;
    r.slice_count = stack.planes;
    return r;
  }
  pass(f, rays, full, s, r);
  read_back(f, f.channels && f.devices ? full : rays, r);
  return r;
}

// Draws the frame into its target (left bound for read_back) and times the GPU work.
void Renderer::Impl::pass(const gl::Frame& f, const Projection& p, const Projection& full,
                          const RenderSettings& s, RenderResult& r) {
  const int cols = p.detector.cols, rows = p.detector.rows;
  const int full_cols = full.detector.cols, full_rows = full.detector.rows;
  const bool spectral_devices = f.channels && f.devices;
  const bool upsample = spectral_devices && (cols != full_cols || rows != full_rows);
  r.step = f.step;
  lut.use(s.attenuation);
  if (f.channels) bins.use(s.beam.table);
  const bool raymarch = s.method == Method::raymarch;
  gl::Program& prog =
      raymarch ? gl::raymarch_program(programs, f, s) : gl::slices_program(programs, f);
  gl::Program* sum =
      f.channels ? &gl::spectral_program(programs, upsample, spectral_devices) : nullptr;
  gl::Program* device_prog =
      spectral_devices ? &devices.program(programs, s.devices.footprint, true) : nullptr;
  std::vector<float> rho;
  gl::SpectralDevices sd;
  if (spectral_devices) {
    rho = devices.slot_density();
    sd.bins = devices.bins(s.beam.table);
  }
  gl::Target& target = f.seed ? byte_target : f.channels ? channel_target : float_target;
  target.bind(cols, rows);
  glBindVertexArray(vao);
  glFinish();  // the frame's timer measures this frame's GPU work only
  const auto t = Clock::now();
  if (raymarch) {
    gl::draw_raymarch(prog, f, p, s, lut.texture());
    if (sum) {
      const int n = int(s.beam.table->mu_rho().size());
      if (spectral_devices) {
        device_slots.bind(full_cols, full_rows);
        glClearColor(0, 0, 0, 0);
        glClear(GL_COLOR_BUFFER_BIT);
        if (devices.prepare(full)) devices.draw(*device_prog, full, rho);
        glBindVertexArray(vao);
        sd.slots0 = device_slots.texture(0);
        sd.slots1 = device_slots.texture(1);
        float_target.bind(full_cols, full_rows);
        gl::draw_spectral(*sum, target.texture(), bins.texture(), n, full_cols, full_rows, &sd);
      } else {
        float_target.bind(cols, rows);
        gl::draw_spectral(*sum, target.texture(), bins.texture(), n, cols, rows);
      }
    }
  } else {
    const gl::SliceStackDrawn drawn = gl::draw_slices(prog, f, p, s, lut.texture());
    r.step = drawn.step;
    r.slice_axis = drawn.axis;
    r.slice_count = drawn.planes;
  }
  glFinish();
  r.render_ms = ms_since(t);
  gl::check_gl(to_string(s.method));
}

void Renderer::Impl::read_back(const gl::Frame& f, const Projection& p, RenderResult& r) {
  const auto t = Clock::now();
  const int cols = p.detector.cols, rows = p.detector.rows;
  r.line_integral = f.seed ? readback.from_transmission(cols, rows, f.band)
                           : readback.line_integrals(cols, rows, f.band);
  r.readback_ms = ms_since(t);
  gl::check_gl("read-back");
}

}  // namespace fluoro
