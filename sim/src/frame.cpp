#include "fluoro/sim/frame.h"

#include <algorithm>
#include <utility>

#include "fluoro/sim/beams.h"
#include "fluoro/sim/devices.h"
#include "fluoro/sim/exposure.h"

namespace fluoro::sim {
namespace {

std::uint64_t splitmix64(std::uint64_t z) {
  z += 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

// Frame n's noise: from the seed and n when the state has a seed; from n alone otherwise.
std::uint64_t noise_seed(const SessionState& s, std::uint64_t number) {
  if (!s.effects.noise_seed) return number * 0x9E3779B97F4A7C15ull;
  return splitmix64(splitmix64(*s.effects.noise_seed) + number);
}

}  // namespace

FramePlan plan_frame(const SessionState& s, glm::dvec3 box_centre, Physiology::Frame physiology,
                     std::shared_ptr<const DeviceScene> devices, std::vector<IodineBolus> boluses,
                     double t_s) {
  FramePlan p;
  p.projection = Projection::from(s.pose, s.detector, box_centre);
  p.settings = beam_settings(s);
  p.settings.devices.scene = std::move(devices);
  p.physiology = std::move(physiology);
  p.settings.motion = p.physiology.motion;
  if (!boluses.empty()) {
    // Iodine needs the material channels; one bin at the effective energy gives the same
    // tissue as the HU table does.
    p.settings.beam = Beam{spectral_table(s.tube), materials()};
    p.settings.contrast.time_s = t_s;
    p.settings.contrast.boluses = std::move(boluses);
  }
  return p;
}

Exposed expose(const SessionState& s, const DoseRate& pulse, const Image& line_integral) {
  Exposed e;
  e.pulse = pulse;
  // Only the ABC reads the transmission and only the scatter model the image: a frame with
  // neither pays nothing, and the ABC takes the model's when it ran.
  e.scatter = frame_scatter(s, line_integral);
  const bool model = s.effects.scatter && s.effects.scatter_spr <= 0;
  if (s.tube.abc && s.subtraction == protocol::Subtraction::off)
    e.transmission = model ? e.scatter.transmission : central_transmission(s, line_integral);
  return e;
}

void TemporalFilter::apply(Image& img, double weight, std::uint64_t number) {
  std::lock_guard lock(mutex_);
  if (last_.cols == img.cols && last_.rows == img.rows && number_ != 0) {
    const double w = std::clamp(weight, 0.0, 1.0);
    for (std::size_t k = 0; k < img.px.size(); ++k) img.px[k] += w * (last_.px[k] - img.px[k]);
  } else {
    number_ = 0;  // another size: this frame starts the history
  }
  if (number > number_) {
    last_ = img;
    number_ = number;
  }
}

void TemporalFilter::reset() {
  std::lock_guard lock(mutex_);
  last_ = Image{};
  number_ = 0;
}

Developed develop(Image p, const SessionState& s, const Exposed& e, std::uint64_t number,
                  TemporalFilter* history) {
  const EffectsState& fx = s.effects;
  Acquisition a;
  a.collimation = fx.collimation;
  a.scatter = e.scatter.model;
  a.noise = fx.noise;
  a.photons_per_pixel = e.pulse.photons_per_pixel;
  a.detector.psf_sigma_px = fx.blur_px;
  Developed d;
  d.image = a.any() ? acquire(p, a, s.detector.width_mm / s.detector.cols, noise_seed(s, number))
                    : std::move(p);
  if (history && fx.temporal_filter > 0)
    history->apply(d.image, fx.temporal_filter, number);
  else if (history)
    history->reset();
  if (fx.collimation.any()) {
    const auto w = field_window(d.image, fx.collimation);
    d.window_lo = w[0];
    d.window_hi = w[1];
  }
  return d;
}

double central_transmission(const SessionState& s, const Image& line_integral) {
  return central_signal(line_integral, 1.0, s.effects.collimation);
}

ScatterEstimate frame_scatter(const SessionState& s, const Image& line_integral) {
  const EffectsState& fx = s.effects;
  ScatterEstimate e;
  if (fx.scatter_spr > 0) {
    e.spr = e.model.spr = fx.scatter_spr;
    return e;
  }
  if (!fx.scatter) return e;
  ScatterScene scene;
  // The patient's centre at the isocentre, where a C-arm puts the anatomy it looks at.
  scene.centre_to_detector_mm = s.pose.sid_mm - s.pose.sod_mm;
  scene.pixel_mm = s.detector.width_mm / s.detector.cols;
  scene.collimation = fx.collimation;
  scene.grid.present = fx.grid;
  // The line integrals' beam: one bin at the mean energy in the effective-energy mode.
  const auto beam = spectrum(s.tube);
  const Spectrum& through =
      s.tube.polychromatic ? *beam : Spectrum::monochromatic(beam->mean_kev());
  return estimate_scatter(line_integral, through, scene);
}

Frame render_frame(Renderer& r, int volume_id, const SessionState& s, glm::dvec3 box_centre,
                   const FrameTime& t, const std::function<void(RenderSettings&)>& adjust) {
  Frame f;
  Physiology physiology;
  std::shared_ptr<const DeviceScene> devices =
      s.devices && !s.lumens.empty() ? device_scene(*s.devices, s.lumens, t.t_s) : s.device_scene;
  f.plan = plan_frame(s, box_centre, physiology.at(s, t.t_s), std::move(devices), {}, t.t_s);
  if (adjust) adjust(f.plan.settings);
  f.render = r.render(volume_id, f.plan.projection, f.plan.settings);
  f.exposure = expose(s, pulse_dose(s), f.render.line_integral);
  if (s.devices) f.tips = tip_pixels(*s.devices, f.plan.projection, f.plan.settings.motion);
  return f;
}

Developed develop(Frame&& f, const SessionState& s, std::uint64_t number, TemporalFilter* history) {
  return develop(std::move(f.render.line_integral), s, f.exposure, number, history);
}

}  // namespace fluoro::sim
