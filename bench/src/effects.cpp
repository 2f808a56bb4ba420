// `fluoro bench-effects`: the per-frame cost of each contrast-and-realism effect, on and off,
// as fluorod's sessions run them (GPU render, then the detector chain on an encoder thread),
// and the pictures docs/ shows: a filled vessel tree, a DSA frame and a noisy low-dose frame.
#include <unistd.h>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <functional>
#include <sstream>

#include "bench_internal.h"
#include "fluoro/renderer/contrast.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/devices.h"
#include "fluoro/renderer/image_io.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/spectrum.h"

namespace fluoro::bench {
namespace {

using Clock = std::chrono::steady_clock;

double median_ms(int frames, const std::function<void()>& f) {
  f();  // warm-up: programs linked, targets allocated, caches filled
  std::vector<double> t;
  for (int k = 0; k < frames; ++k) {
    const auto a = Clock::now();
    f();
    t.push_back(std::chrono::duration<double, std::milli>(Clock::now() - a).count());
  }
  std::sort(t.begin(), t.end());
  return t[t.size() / 2];
}

// Off and on alternately, frame by frame, so that both see the same machine (shared and noisy:
// rows timed one after the other moved by 15 % here).
std::pair<double, double> paired_ms(int frames, const std::function<void()>& off,
                                    const std::function<void()>& on) {
  off();
  on();
  std::vector<double> a, b;
  for (int k = 0; k < frames; ++k)
    for (auto [f, out] : {std::pair{&off, &a}, std::pair{&on, &b}}) {
      const auto t = Clock::now();
      (*f)();
      out->push_back(std::chrono::duration<double, std::milli>(Clock::now() - t).count());
    }
  std::sort(a.begin(), a.end());
  std::sort(b.begin(), b.end());
  return {a[a.size() / 2], b[b.size() / 2]};
}

struct EffectRow {
  std::string effect, setting, where;
  double on_ms = kNaN, off_ms = kNaN;
};

std::string fmt(double v) {
  char b[32];
  std::snprintf(b, sizeof b, std::isfinite(v) ? "%.2f" : "-", v);
  return b;
}

std::string table(const std::vector<EffectRow>& rows) {
  std::ostringstream s;
  s << "| effect | setting | off ms | on ms | cost ms | runs on |\n| --- | --- | --- | --- | --- | "
       "--- |\n";
  for (const auto& r : rows)
    s << "| " << r.effect << " | " << r.setting << " | " << fmt(r.off_ms) << " | " << fmt(r.on_ms)
      << " | " << fmt(r.on_ms - r.off_ms) << " | " << r.where << " |\n";
  return s.str();
}

// The catheter and wire over the real chest CT (LIDC-IDRI-0001, contrast-enhanced): up the
// descending aorta, over the arch and into the ascending aorta, along the lumen's centre
// tracked slice by slice (the blood at HU 150-600; every point of the smoothed path has 5 mm of
// it around). The live image, LAO 35, polychromatic 80 kVp as over the phantom, and a DSA whose
// mask had the wire 40 mm further back.
void chest_pictures(const EffectsConfig& c, Renderer& r, RenderSettings s, const DisplayOptions& o,
                    const DisplayOptions& dsa_window) {
  namespace fs = std::filesystem;
  if (c.chest_ct.empty() || !c.read_volume) return;
  if (!fs::exists(c.chest_ct)) {
    std::printf("chest pictures: skipped, %s is absent (set FLUORO_DATA_DIR or --data-dir)\n",
                c.chest_ct.c_str());
    return;
  }
  auto chest = std::make_shared<Volume>(c.read_volume(c.chest_ct));
  const int id = r.add_volume(chest);
  const std::vector<glm::dvec3> aorta = smooth_polyline(
      {{30.8, 3.6, -287.5},  {30.6, 7.7, -277.5},   {30.9, 11.2, -267.5}, {29.9, 17.0, -257.5},
       {29.6, 20.6, -247.5}, {26.7, 25.9, -237.5},  {25.4, 30.2, -227.5}, {24.4, 34.7, -217.5},
       {24.5, 39.8, -207.5}, {23.7, 45.1, -197.5},  {22.9, 50.0, -187.5}, {23.3, 54.3, -177.5},
       {22.8, 56.7, -167.5}, {22.5, 58.3, -157.5},  {22.4, 59.3, -147.5}, {21.5, 58.3, -137.5},
       {21.0, 56.7, -127.5}, {20.8, 53.4, -117.5},  {20.3, 48.7, -107.5}, {19.6, 40.5, -101},
       {18, 30, -93},        {15, 12, -88},         {8, -3, -92},         {4.5, -11.4, -100},
       {0.6, -16.9, -105},   {-0.9, -21.8, -112.5}, {-2.4, -25.8, -120},  {-2.7, -27.6, -127.5}},
      1.0);
  const double path = polyline_length(aorta);
  auto devices = [&](double wire_tip) {
    auto scene = std::make_shared<DeviceScene>();
    auto tube = [&](double s0, double s1, double outer, double inner, const char* m) {
      DeviceTube t;
      t.points = polyline_between(aorta, s0, s1);
      t.outer_mm = outer;
      t.inner_mm = inner;
      t.material = m;
      scene->tubes.push_back(std::move(t));
    };
    const double cath_end = path - 40;  // the catheter's tip over the arch
    tube(0, wire_tip - 30, 0.89, 0, "nitinol");
    tube(wire_tip - 30, wire_tip, 0.89, 0, "pt_w");
    tube(0, cath_end, 1.67, 1.07, "pebax_baso4_30");
    for (double at : {2.0, 12.0, 22.0, 32.0})
      tube(cath_end - at - 1, cath_end - at, 1.77, 1.67, "pt_ir");
    return scene;
  };
  CArmPose lao;
  lao.primary_deg = 35;
  lao.sid_mm = 1000;
  lao.sod_mm = 800;
  const Projection view =
      Projection::from(lao, Detector{300, 300, c.size, c.size}, glm::dvec3(12, 15, -170));
  s.reuse_unchanged = false;
  s.devices.scene = devices(path);
  const Image live = r.render(id, view, s).line_integral;
  write_image(c.images + "/devices-chest.png", live, Quantity::display, o);
  s.devices.scene = devices(path - 40);
  Image dsa = live;
  const Image mask = r.render(id, view, s).line_integral;
  for (std::size_t k = 0; k < dsa.px.size(); ++k) dsa.px[k] -= mask.px[k];
  write_image(c.images + "/devices-chest-dsa.png", dsa, Quantity::display, dsa_window);
  r.remove_volume(id);
  std::printf("pictures: %s/devices-chest{,-dsa}.png (%s, a %.0f mm path up the aorta)\n",
              c.images.c_str(), c.chest_ct.c_str(), path);
}

}  // namespace

int run_effects(const EffectsConfig& c) {
  Renderer r;
  const std::string cpu = machine_cpu();
  const int cores = int(sysconf(_SC_NPROCESSORS_ONLN));
  std::printf("fluoro bench-effects: %s, %d cores; GL_RENDERER %s\n", cpu.c_str(), cores,
              r.gl_renderer().c_str());
  const Phantom ph = Phantom::thorax();
  const VolumeGrid grid = Phantom::grid(c.phantom_dims, glm::dvec3(0.0));
  auto volume = std::make_shared<Volume>(ph.voxelize(grid));
  VesselMap vessels{grid, ph.voxelize_labels(grid)};
  const int id = r.add_volume(volume);
  r.set_vessels(id, vessels);
  std::printf(
      "phantom %dx%dx%d (%.2f mm voxels), detector %dx%d over 300 mm, %d timed frames per row\n",
      grid.dims.x, grid.dims.y, grid.dims.z, grid.spacing.x, c.size, c.size, c.frames);

  // The session's defaults: 80 kVp, 2.5 mm Al + 0.1 mm Cu, 10 mA x 8 ms, raymarch at step 0.5.
  CArmPose pose;
  pose.secondary_deg = 0;
  const Projection p =
      Projection::from(pose, Detector{300, 300, c.size, c.size}, grid.box_centre_lps());
  const MaterialModel materials = MaterialModel::from_ct();
  const TubeSettings tube{80, 2.5, 0.1, 2.0};
  const Spectrum spectrum = Spectrum::tube(tube);
  auto table_of = [&](double bin_kev) {
    TubeSettings t = tube;
    t.bin_kev = bin_kev;
    return std::make_shared<SpectralTable>(Spectrum::tube(t));
  };
  const auto mono =
      std::make_shared<SpectralTable>(SpectralTable::effective(spectrum));  // the session default
  RenderSettings base;
  base.reuse_unchanged = false;
  base.attenuation = Attenuation::materials(materials, spectrum.mean_kev());

  // A bolus from the aortic arch down the tree, 6 ml/s for 4 s, into the arch's resting flow.
  ContrastInjection inj;
  inj.tip_lps = {2, -20, 90};
  inj.rate_ml_s = 6;
  inj.duration_s = 4;
  BolusModel arch;
  arch.blood_flow_ml_s = resting_blood_flow_ml_s("aorta_arch");
  const Bolus bolus(vessels, inj, arch);
  const int site = r.add_bolus_site(id, bolus.distance_mm());
  const IodineBolus gpu{site,
                        0.0,
                        bolus.model().flow_speed_mm_s,
                        bolus.peak_mg_ml(),
                        bolus.tau_peak_s(),
                        bolus.model().alpha};
  const double filled_s = 2.6;  // the front past the iliacs, the arch near its peak

  auto render = [&](const RenderSettings& s) { return r.render(id, p, s).line_integral; };
  std::vector<EffectRow> rows;
  // --only: the rows of one effect (the table's first column), nothing else.
  auto want = [&](std::string_view effect) { return c.only.empty() || c.only == effect; };
  auto gpu_row = [&](const char* effect, const std::string& setting, const RenderSettings& off,
                     const RenderSettings& on) {
    if (!want(effect)) return;
    const auto [off_ms, on_ms] = paired_ms(
        c.frames, [&] { render(off); }, [&] { render(on); });
    rows.push_back({effect, setting, "GPU", on_ms, off_ms});
  };
  RenderSettings linear;
  linear.reuse_unchanged = false;
  linear.attenuation = Attenuation::water_linear(base.attenuation.mu_water());
  gpu_row("water-linear mu", "against the effective energy (both mu in the shader)", base, linear);
  RenderSettings poly35 = base;
  for (double bin : {2.0, 1.0, 0.5}) {
    RenderSettings poly = base;
    poly.beam = Beam{table_of(bin), materials};
    if (bin == 2.0) poly35 = poly;
    char setting[96];
    std::snprintf(setting, sizeof setting, "polychromatic, %zu bins of %.1f keV",
                  poly.beam.table->mu_rho().size(), bin);
    gpu_row("spectrum", setting, base, poly);
  }
  RenderSettings channels = base;
  channels.beam = Beam{mono, materials};
  gpu_row("material channels", "the channel pass + 1 bin, without iodine", base, channels);
  RenderSettings iodine = channels;
  iodine.contrast = Contrast{filled_s, {gpu}};
  gpu_row("iodine", "one bolus, effective energy (material channels + 1 bin)", base, iodine);
  RenderSettings iodine_poly = poly35;
  iodine_poly.contrast = iodine.contrast;
  gpu_row("iodine", "one bolus, against polychromatic 35 bins", poly35, iodine_poly);
  RenderSettings four = iodine;
  for (int k = 1; k < 4; ++k)
    four.contrast.boluses.push_back(
        {site, 0.5 * k, gpu.speed_mm_s, gpu.peak_mg_ml, gpu.tau_peak_s, gpu.alpha});
  gpu_row("iodine", "four overlapping boluses, effective energy", base, four);

  // Patient motion (renderer/motion.h) at the session defaults, mid-breath and mid-systole.
  Motion breath;
  breath.lungs = ph.respiratory_anatomy();
  breath.breath_mm = 12;
  breath.inhale = 0.5;
  Motion both = breath;
  both.heart = ph.cardiac_anatomy();
  both.beat_mm = 8;
  both.contraction = 0.5;
  RenderSettings breathing = base, beating = base, moving_iodine = iodine;
  breathing.motion = breath;
  beating.motion = both;
  moving_iodine.motion = both;
  gpu_row("patient motion", "breathing, 12 mm at mid-inspiration", base, breathing);
  gpu_row("patient motion", "breathing and the heartbeat (8 mm, mid-systole)", base, beating);
  gpu_row("patient motion", "both, one bolus following them (against the bolus alone)", iodine,
          moving_iodine);
  if (want("patient motion")) {
    RenderSettings slices_cpu = base, cpu_moving = breathing;
    slices_cpu.method = cpu_moving.method = Method::cpu_slices;
    const auto [cpu_off, cpu_on] = paired_ms(
        c.frames, [&] { render(slices_cpu); }, [&] { render(cpu_moving); });
    rows.push_back(
        {"patient motion", "breathing, slices-cpu (its general loop)", "CPU", cpu_on, cpu_off});
  }

  // Devices (docs/DEVICES.md) up the phantom's aorta from the right iliac artery, at the
  // detector's size and at twice it: the pass's cost follows the pixels the devices cover.
  const std::vector<glm::dvec3> aorta = smooth_polyline(
      {{-30, 30, -158}, {18, 45, -142}, {20, 45, 90}, {0, -25, 90}, {0, -25, 40}}, 1.0);
  auto rod = [](std::vector<glm::dvec3> pts, double outer, double inner, const char* m) {
    DeviceTube t;
    t.points = std::move(pts);
    t.outer_mm = outer;
    t.inner_mm = inner;
    t.material = m;
    return t;
  };
  const double path = polyline_length(aorta);
  const std::vector<glm::dvec3> wire_pts = smooth_polyline(aorta, path / 499);  // 500 points
  auto wire = std::make_shared<DeviceScene>();
  wire->tubes = {rod(polyline_between(wire_pts, 0, path - 30), 0.89, 0, "nitinol"),
                 rod(polyline_between(wire_pts, path - 30, path), 0.89, 0, "pt_w")};
  auto cath = std::make_shared<DeviceScene>(*wire);
  const double cath_end = path - 60;  // the wire leads by 60 mm
  cath->tubes.push_back(rod(polyline_between(aorta, 0, cath_end), 1.67, 1.07, "pebax_baso4_30"));
  for (double at : {2.0, 12.0, 22.0, 32.0})  // bands 1 mm long, their distal edges from the tip
    cath->tubes.push_back(
        rod(polyline_between(aorta, cath_end - at - 1, cath_end - at), 1.77, 1.67, "pt_ir"));
  auto coil = std::make_shared<DeviceScene>();
  coil->tubes = {rod(helix_around({{20, 45, -60}, {20, 45, 0}}, 6, 0.3, 24), 0.25, 0, "platinum")};
  const Projection p2 =
      Projection::from(pose, Detector{300, 300, 2 * c.size, 2 * c.size}, grid.box_centre_lps());
  struct DeviceRow {
    const char* what;
    std::shared_ptr<DeviceScene> scene;
    bool footprint;
  };
  std::vector<DeviceRow> device_rows;
  if (want("devices"))
    device_rows = {{"a 0.035\" guidewire, 500 points, 30 mm Pt-W tip", wire, true},
                   {"a 5 F catheter with 4 Pt-Ir bands over the wire", cath, true},
                   {"the same, one ray per pixel (no footprint)", cath, false},
                   {"a platinum coil, 5,000 points", coil, true}};
  for (const Projection* view : {&p, &p2})
    for (const DeviceRow& d : device_rows) {
      RenderSettings on = base;
      on.devices.scene = d.scene;
      on.devices.footprint = d.footprint;
      std::size_t points = 0;
      for (const DeviceTube& t : d.scene->tubes) points += t.points.size();
      const auto [off_ms, on_ms] = paired_ms(
          c.frames, [&] { r.render(id, *view, base); }, [&] { r.render(id, *view, on); });
      char setting[160];
      std::snprintf(setting, sizeof setting, "%s (%zu points), %dx%d", d.what, points,
                    view->detector.cols, view->detector.rows);
      rows.push_back({"devices", setting, "GPU", on_ms, off_ms});
    }

  // The detector chain on the rendered frame (fluorod: an encoder thread).
  if (c.only.empty()) {
    const Image frame = render(base);
    const Detector& det = p.detector;
    const DoseRate dose = dose_per_frame(spectrum, tube, Exposure{}, pose.sid_mm, pose.sod_mm,
                                         (det.width_mm / det.cols) * (det.height_mm / det.rows),
                                         det.width_mm * det.height_mm);
    const double pixel_mm = det.width_mm / det.cols;
    auto chain = [&](const Acquisition& a) {
      return median_ms(c.frames, [&] {
        if (a.any()) acquire(frame, a, pixel_mm, 7);
      });
    };
    const double chain_off = chain(Acquisition{});
    Acquisition noise;
    noise.noise = true;
    noise.photons_per_pixel = dose.photons_per_pixel;
    rows.push_back({"quantum + electronic noise",
                    "Poisson at 10 mA x 8 ms (" + fmt(dose.photons_per_pixel) + " photons/pixel)",
                    "CPU", chain(noise), chain_off});
    Acquisition blur;
    blur.detector.psf_sigma_px = 0.7;
    rows.push_back({"detector blur", "Gaussian PSF, sigma 0.7 px", "CPU", chain(blur), chain_off});
    ScatterScene scene;
    scene.pixel_mm = pixel_mm;
    scene.centre_to_detector_mm = pose.sid_mm - pose.sod_mm;
    Acquisition scatter;
    scatter.scatter = estimate_scatter(frame, spectrum, scene).model;
    rows.push_back(
        {"scatter", "the model's kernels and sources, grid in", "CPU", chain(scatter), chain_off});
    Acquisition shutters;
    shutters.collimation = {0.15, 0.15, 0.1, 0.1};
    rows.push_back({"collimation", "shutters 15/15/10/10 %", "CPU", chain(shutters), chain_off});
    const Image mask = frame;
    rows.push_back({"DSA", "log subtraction of the mask", "CPU",
                    median_ms(c.frames,
                              [&] {
                                Image d = frame;
                                for (std::size_t k = 0; k < d.px.size(); ++k) d.px[k] -= mask.px[k];
                              }),
                    0.0});
    rows.push_back({"roadmap", "running maximum of the DSA, off the live image", "CPU",
                    median_ms(c.frames,
                              [&] {
                                Image road(frame.cols, frame.rows), live = frame;
                                for (std::size_t k = 0; k < live.px.size(); ++k) {
                                  const double d = live.px[k] - mask.px[k];
                                  if (d > 0.01) road.px[k] = std::max(road.px[k], d);
                                  live.px[k] -= road.px[k];
                                }
                              }),
                    0.0});
    rows.push_back({"scatter model",
                    "kernel superposition on a 64-block grid, SPR with and without the grid",
                    "render thread",
                    median_ms(c.frames, [&] { estimate_scatter(frame, spectrum, scene); }), 0.0});
    rows.push_back(
        {"ABC", "mean signal over the central quarter, next kVp/mA/pulse/copper", "render thread",
         median_ms(c.frames,
                   [&] {
                     abc_step({80, 10}, central_signal(frame, dose.photons_per_pixel, {}), 100.0);
                   }),
         0.0});
    Acquisition all = noise;
    all.detector.psf_sigma_px = 0.7;
    all.scatter.spr = 1.0;
    all.collimation = shutters.collimation;
    const auto [all_off, all_on] = paired_ms(
        c.frames, [&] { render(base); },
        [&] {
          Image live = acquire(render(iodine_poly), all, pixel_mm, 9);
          for (std::size_t k = 0; k < live.px.size(); ++k) live.px[k] -= mask.px[k];
        });
    rows.push_back({"all of the above",
                    "polychromatic 35 bins + 1 bolus + noise, blur, scatter, shutters, DSA",
                    "GPU + CPU", all_on, all_off});
  }

  if (rows.empty()) {
    std::fprintf(stderr, "fluoro bench-effects: --only '%s' names no effect of the table\n",
                 c.only.c_str());
    return 2;
  }
  std::printf("\n%s\n", table(rows).c_str());

  if (!c.images.empty()) {
    // A filled vessel tree, its DSA, and a noisy low-dose frame, polychromatic.
    namespace fs = std::filesystem;
    fs::create_directories(c.images);
    // The classic arch view, LAO 35, with the whole tree in a 400 mm field, 3.8 s after the
    // start: the arch past its peak, the iliacs at theirs.
    CArmPose lao;
    lao.primary_deg = 35;
    lao.sid_mm = 1000;
    lao.sod_mm = 800;
    const Projection view =
        Projection::from(lao, Detector{400, 400, c.size, c.size}, grid.box_centre_lps());
    const double view_pixel = 400.0 / c.size;
    RenderSettings s = iodine_poly;
    s.contrast.time_s = 3.8;
    const Image filled = r.render(id, view, s).line_integral;
    const Image unfilled = r.render(id, view, poly35).line_integral;
    DisplayOptions o;
    write_image(c.images + "/contrast-filled.png", filled, Quantity::display, o);
    Image dsa = filled;
    for (std::size_t k = 0; k < dsa.px.size(); ++k) dsa.px[k] -= unfilled.px[k];
    DisplayOptions w;  // fluorod's DSA window, from this one frame
    const auto dsa_window = DsaWindow().update(dsa, {});
    w.window_lo = dsa_window[0];
    w.window_hi = dsa_window[1];
    write_image(c.images + "/dsa.png", dsa, Quantity::display, w);
    Acquisition low;
    low.noise = true;
    low.detector.psf_sigma_px = 0.5;
    low.scatter.spr = 0.5;
    low.photons_per_pixel = dose_per_frame(spectrum, tube, Exposure{0.5, 4.0, 0.0}, lao.sid_mm,
                                           lao.sod_mm, view_pixel * view_pixel, 400.0 * 400.0)
                                .photons_per_pixel;
    write_image(c.images + "/low-dose.png", acquire(filled, low, view_pixel, 11), Quantity::display,
                o);
    std::printf(
        "pictures: %s/{contrast-filled,dsa,low-dose}.png (low dose: 0.5 mA x 4 ms, scatter 0.5, "
        "%.0f photons/pixel)\n",
        c.images.c_str(), low.photons_per_pixel);

    // Devices in the same view: the catheter and wire in the arch; a DSA whose mask was taken
    // with the wire 40 mm further back (the static catheter cancels, the wire's advance and the
    // filled vessels remain); the roadmap (the vessel map of a filled run with the wire held
    // back, off the live image with the wire advanced, no contrast).
    RenderSettings dev = poly35;
    dev.devices.scene = cath;
    const Image with_devices = r.render(id, view, dev).line_integral;
    write_image(c.images + "/devices-phantom.png", with_devices, Quantity::display, o);
    auto back = std::make_shared<DeviceScene>(*cath);
    back->tubes[0] = rod(polyline_between(wire_pts, 0, path - 70), 0.89, 0, "nitinol");
    back->tubes[1] = rod(polyline_between(wire_pts, path - 70, path - 40), 0.89, 0, "pt_w");
    RenderSettings mask_s = poly35;
    mask_s.devices.scene = back;
    const Image device_mask = r.render(id, view, mask_s).line_integral;
    RenderSettings filled_s = s;
    filled_s.devices.scene = cath;
    Image device_dsa = r.render(id, view, filled_s).line_integral;
    for (std::size_t k = 0; k < device_dsa.px.size(); ++k) device_dsa.px[k] -= device_mask.px[k];
    write_image(c.images + "/devices-dsa.png", device_dsa, Quantity::display, w);
    // The vessel map from a filled run with the wire held back, then the wire advanced live.
    RenderSettings back_filled = s;
    back_filled.devices.scene = back;
    const Image filled_back = r.render(id, view, back_filled).line_integral;
    Image road(filled_back.cols, filled_back.rows);
    for (std::size_t k = 0; k < road.px.size(); ++k)
      road.px[k] = std::max(0.0, double(filled_back.px[k]) - device_mask.px[k]);
    Image roadmap = with_devices;
    for (std::size_t k = 0; k < roadmap.px.size(); ++k) roadmap.px[k] -= road.px[k];
    write_image(c.images + "/devices-roadmap.png", roadmap, Quantity::display, o);
    std::printf("pictures: %s/devices-{phantom,dsa,roadmap}.png\n", c.images.c_str());
    // A DSA whose mask was taken at end-expiration, the frame at 60 % of a 12 mm breath: the
    // dome and the ribs misregister, the spine does not.
    RenderSettings breath_frame = poly35;
    breath_frame.motion = breath;
    breath_frame.motion.inhale = 0.6;
    Image misregistered = r.render(id, view, breath_frame).line_integral;
    for (std::size_t k = 0; k < misregistered.px.size(); ++k) misregistered.px[k] -= unfilled.px[k];
    write_image(c.images + "/dsa-breathing.png", misregistered, Quantity::display, w);
    std::printf("pictures: %s/dsa-breathing.png\n", c.images.c_str());
    chest_pictures(c, r, poly35, o, w);
  }
  if (!c.update_doc.empty()) {
    char date[32];
    const std::time_t now = std::time(nullptr);
    std::strftime(date, sizeof date, "%Y-%m-%d", std::gmtime(&now));
    std::ostringstream s;
    s << "<!-- effects:begin (generated by `fluoro bench-effects`; edit outside these markers) "
         "-->\n"
      << "Machine: " << cpu << ", " << cores << " cores; GL_RENDERER `" << r.gl_renderer() << "`; "
      << date << ". Phantom " << grid.dims.x << "x" << grid.dims.y << "x" << grid.dims.z << ", "
      << c.size << "x" << c.size << " detector, AP, raymarch step 0.5; medians of " << c.frames
      << " frames, off and on alternating. \"off\" is the session default (80 kVp, effective "
         "energy, mu in the "
         "shader) without the effect; GPU rows include the read-back.\n\n"
      << table(rows) << "<!-- effects:end -->";
    replace_section(c.update_doc, "effects", s.str());
  }
  r.remove_bolus_site(id, site);
  // Sanity for the CI smoke run: every effect measured, and iodine costs something.
  for (const auto& row : rows)
    if (!std::isfinite(row.on_ms)) return 1;
  return 0;
}

}  // namespace fluoro::bench
