// The renderer: CT volumes resident in GPU textures, rendered into detector images by one of
// several methods (docs/PHYSICS.md compares their speed and error).
//
// Threading: a Renderer creates its own headless EGL/OpenGL context, current on the thread that
// constructs it. Every member must be called from that thread (the render thread); other
// threads post work to it. Not copyable.
#pragma once

#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/contrast.h"
#include "fluoro/renderer/devices.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"
#include "fluoro/renderer/motion.h"
#include "fluoro/renderer/spectrum.h"
#include "fluoro/renderer/volume.h"

namespace fluoro {

// A setting the renderer refuses (Renderer::render's preconditions, method_from_string). A
// std::invalid_argument whose what() is the full message; field() names the setting as a
// client sends it where one corresponds ("detector", "method", "beam", "volume"), else as
// RenderSettings spells it ("step", "rays_per_voxel", "contrast"); reason() is the message
// without a leading "<field>: ", for an error that carries the field on its own.
class InvalidSetting : public std::invalid_argument {
 public:
  InvalidSetting(std::string field, const std::string& message);
  const std::string& field() const noexcept { return field_; }
  const std::string& reason() const noexcept { return reason_; }

 private:
  std::string field_, reason_;
};

enum class Method {
  seed,        // the founding paper: 2D slice stack, paired textures, 8-bit blending (GPU)
  slices,      // the slice stack made exact: obliquity-corrected mu*dl, float accumulation (GPU)
  raymarch,    // per-pixel ray/box clip and trilinear march at a fixed step (GPU)
  siddon,      // exact voxel-constant integrals, double precision (CPU, all cores)
  cpu_slices,  // "slices-cpu": the slices integral computed natively on the CPU (all cores)
};
const char* to_string(Method m);
Method method_from_string(const std::string& s);  // throws InvalidSetting

// How a volume's HU are held on the GPU. Every format stores h = HU / 32767 and filters it
// trilinearly; they differ in bytes and precision (docs/BENCHMARKS.md measures both).
enum class TextureFormat {
  snorm16,  // exact for every int16 HU; 2 bytes per voxel (the default)
  half16,   // half float: 11-bit mantissa (+-0.5 HU at 1000 HU); 2 bytes; faster on llvmpipe
  float32,  // exact; 4 bytes per voxel (a baseline for the benchmark)
};
const char* to_string(TextureFormat f);
TextureFormat texture_format_from_string(const std::string& s);  // throws std::invalid_argument

// A polychromatic beam (docs/PHYSICS.md, "Polychromatic beam"). The volume is traversed once,
// accumulating the areal density (g/cm^2) of soft tissue, bone and iodine in three channels of
// one float target; a second pass takes the spectral sum per pixel,
// p = -ln sum_E S(E) exp(-sum_m (mu/rho)_m(E) (rho l)_m), so the bins cost one cheap pass over
// the pixels, not a traversal each. raymarch only.
struct Beam {
  std::shared_ptr<const SpectralTable> table;  // null: monochromatic (RenderSettings::attenuation)
  MaterialModel materials;
  bool operator==(const Beam&) const = default;  // the same table object, the same model
};
inline constexpr std::size_t kMaxSpectralBins = 1024;

// One injection's bolus as the frame shader evaluates it (contrast.h, Bolus: the same curve):
// c(x, t) = vessel_fraction(x) * peak * g(t - start - d_site(x) / speed), g the gamma variate
// of shape alpha peaking at tau_peak.
struct IodineBolus {
  int site = 0;        // add_bolus_site()
  double start_s = 0;  // session time the injection began
  double speed_mm_s = 150;
  double peak_mg_ml = 0;  // diluted iodine concentration at the curve's peak
  double tau_peak_s = 1, alpha = 3;
  bool operator==(const IodineBolus&) const = default;
};
inline constexpr int kMaxBolusSites = 4;  // distance fields sampled per frame, at most
inline constexpr int kMaxBoluses = 8;     // injections evaluated per frame, at most
struct Contrast {
  double time_s = 0;                 // session time of the frame
  std::vector<IodineBolus> boluses;  // empty: no iodine, no cost
  bool operator==(const Contrast&) const = default;
};

// Interventional devices (devices.h): a pass of their own after the anatomy, its cost growing
// with the pixels the devices cover. Every method renders them; the scene is validated once per
// scene object.
struct Devices {
  std::shared_ptr<const DeviceScene> scene;  // null or no tubes: no device pass, no cost
  // Each pixel takes the devices' mean chord over its square footprint (integrated across the
  // device exactly, sampled along it), so a sub-pixel move changes no total; off: the chord
  // of the one ray through the pixel's centre.
  bool footprint = true;
  bool operator==(const Devices&) const = default;  // the same scene object
};

struct RenderSettings {
  Method method = Method::raymarch;
  // Sample spacing in voxels (index space, so anisotropic voxels get as many samples each);
  // 0 picks the method's default (default_step()). Ignored by siddon; seed derives its slice
  // spacing from the voxel anisotropy as the paper does.
  double step = 0.0;
  Attenuation attenuation = Attenuation::water_linear(0.0206);
  // Optimisations (docs/BENCHMARKS.md measures each on and off; neither changes the result):
  bool skip_empty = true;  // raymarch: skip groups of samples in air bricks (brick grid)
  bool linear_mu = true;   // mu computed in the shader (Attenuation::pieces), no LUT fetch
  // Rays per voxel across the beam (0: one ray per detector pixel). Where the detector's pixels,
  // projected to the isocentre, are finer than this calls for, the frame is rendered with fewer
  // rays and resampled bilinearly to the detector: the image then holds no more detail than the
  // volume does. An approximation with its own error, which the benchmark reports.
  double rays_per_voxel = 0.0;
  // slices-cpu: cast every other pixel of every other row first, then the pixels between them
  // only where those rays' second differences say bilinear interpolation would miss by more
  // than this fraction of p (of 0.05 at least); interpolate the rest. 0: cast every pixel.
  // A thin structure that falls wholly between the first rays can be missed: the benchmark
  // reports the error.
  double refine_tolerance = 0.0;
  // When volume, projection and settings equal the previous frame's, return that frame's line
  // integrals instead of rendering the static anatomy again (RenderResult::reused). Off for
  // measuring fresh renders.
  bool reuse_unchanged = true;
  Beam beam;          // polychromatic when beam.table is set
  Contrast contrast;  // iodine in the vessels (needs beam.table: a one-bin table is monochromatic)
  Devices devices;
  // Breathing and the heartbeat at the frame's phase (motion.h): the anatomy, the iodine and
  // the devices follow it. Inactive: no motion code, no cost. siddon refuses it.
  Motion motion;
  bool operator==(const RenderSettings&) const = default;
};
double default_step(Method m);

struct RenderResult {
  Image line_integral;       // p = integral of mu dl (unitless); I/I0 = exp(-p)
  double render_ms = 0.0;    // GPU work (finished) or CPU compute
  double readback_ms = 0.0;  // GPU -> host copy
  double step = 0.0;         // the step used (voxels); 0 for siddon
  int slice_axis = -1;       // seed/slices: volume axis of the stack (0 = i, 1 = j, 2 = k)
  int slice_count = 0;       // seed/slices: planes drawn
  int ray_cols = 0,
      ray_rows = 0;         // rays actually cast (less than the detector with rays_per_voxel)
  bool reused = false;      // the previous frame's image, nothing rendered (render_ms = 0)
  double cast_share = 1.0;  // refine_tolerance: the share of the pixels whose rays were cast
};

// Detector rows [first, first + count) of a frame: a long frame rendered in parts, each a
// short job between other sessions' frames (count 0: every row).
struct RowBand {
  int first = 0, count = 0;
  bool all() const { return count == 0; }
};
// Whether render() takes a band with these settings: the GPU methods with one ray per pixel,
// but not a polychromatic beam with devices (those devices join at the detector's pixels
// after the sum).
bool renders_in_bands(const RenderSettings& s);

class Renderer {
 public:
  Renderer();  // throws std::runtime_error when no EGL display works, listing what was tried
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  std::string gl_renderer() const;  // GL_RENDERER, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"
  std::string gl_version() const;
  std::string egl_platform() const;  // which EGL display was chosen

  // Uploads the volume once (16 bits per voxel, padding clamped to air) and keeps it resident,
  // with a brick grid (one byte per 8x8x8 voxels) marking where the volume is not air.
  // The host copy is shared, not duplicated (the CPU method reads it). Throws
  // std::runtime_error if the volume does not fit the GPU's texture limits or memory.
  int add_volume(const std::shared_ptr<const Volume>& v,
                 TextureFormat format = TextureFormat::snorm16);
  // The same upload in steps, for a render thread that keeps serving frames while a large
  // volume goes up: begin_volume allocates the texture (throws as add_volume does); each
  // upload_step sends at most max_bytes of slices and returns true once the volume is complete.
  // Rendering an incomplete volume throws; remove_volume abandons the upload.
  int begin_volume(const std::shared_ptr<const Volume>& v,
                   TextureFormat format = TextureFormat::snorm16);
  bool upload_step(int id, std::size_t max_bytes = std::size_t(8) << 20);
  void remove_volume(int id);
  std::size_t gpu_bytes(int id) const;
  int max_texture_3d() const;  // GL_MAX_3D_TEXTURE_SIZE: a volume's largest axis

  // Contrast: the volume's vessels, kept as a mask over their bounding box (voxels with a
  // label > 0; partial volume comes from trilinear filtering). Throws std::invalid_argument
  // when the map's grid is not the volume's.
  void set_vessels(int volume_id, const VesselMap& vessels);
  bool has_vessels(int volume_id) const;
  // A distance field (mm, one per voxel of the volume's grid, infinity outside the reach of the
  // tip: Bolus::distance_mm()) for the frame shader; returns its site id. At most
  // kMaxBolusSites per volume: remove the ones no longer needed.
  int add_bolus_site(int volume_id, const std::vector<float>& distance_mm);
  void remove_bolus_site(int volume_id, int site);
  std::vector<int> volume_ids() const;

  // Throws InvalidSetting when the settings, the projection's detector or the volume (unknown,
  // still uploading, without the vessels or sites its contrast names) cannot be rendered.
  RenderResult render(int volume_id, const Projection& p, const RenderSettings& s);
  // Only the band's rows are rendered and filled (the others are 0), each as the whole frame
  // would have them. Throws InvalidSetting naming "rows" for a band outside the detector or
  // settings that renders_in_bands() refuses.
  RenderResult render(int volume_id, const Projection& p, const RenderSettings& s, RowBand rows);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace fluoro
