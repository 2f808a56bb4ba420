// `fluoro render`: one frame or a sweep, made by the simulation's frame function (sim/frame.h)
// from a session spec, as fluorod streams it: --spec FILE is a session spec (the same JSON, the
// same checks and refusals), and the geometry and display flags are spec fields on top of it.
// What only the command line has: the volume as a file, the phantom's voxels, the method's
// tuning (--step, --rays-per-voxel, --refine-tolerance, --isocenter), the CPU references
// (trilinear-ref, analytic) and the reference attenuation models (--mu-water, --kev,
// --tissue-model), which replace the tube's beam and are named so in the sidecar.
// Sections:
//   Helpers ......... paths, the reference models, the capped spec file (read_capped)
//   Flags ........... the flags that are spec fields (flags_over)
//   Runs ............ a sweep as one DICOM XA run (RunWriter)
//   cmd_render ...... the state, the frames, the files and their sidecars
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <iostream>
#include <iterator>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "commands.h"
#include "fluoro/dicom/rdsr.h"
#include "fluoro/dicom/run.h"
#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image_io.h"
#include "fluoro/renderer/reference.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/volume_io.h"
#include "fluoro/sim/beams.h"
#include "fluoro/sim/exposure.h"
#include "fluoro/sim/frame.h"
#include "fluoro/sim/run_header.h"

namespace fluoro::cli {
namespace {

using nlohmann::json;

std::string json_path(const std::string& out) {
  const auto dot = out.find_last_of('.');
  const auto slash = out.find_last_of('/');
  const bool has_ext = dot != std::string::npos && (slash == std::string::npos || dot > slash);
  return (has_ext ? out.substr(0, dot) : out) + ".json";
}

std::string frame_path(const std::string& out, int index, int count) {
  if (count <= 1) return out;
  char num[16];
  std::snprintf(num, sizeof num, "_%03d", index);
  const auto dot = out.find_last_of('.');
  if (dot == std::string::npos) return out + num;
  return out.substr(0, dot) + num + out.substr(dot);
}

std::string lower_ext(const std::string& path) {
  const auto dot = path.find_last_of('.');
  const auto slash = path.find_last_of('/');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  std::string e = path.substr(dot);
  for (char& c : e) c = char(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

// A reference attenuation model when one is asked for (nullopt: the spec's beam).
std::optional<Attenuation> reference_model(const Options& o) {
  if (o.has("--mu-water") && o.has("--kev")) throw UsageError("give --mu-water or --kev, not both");
  const std::string model = o.str("--tissue-model").value_or("water");
  if (model == "water-bone") {
    if (!o.has("--kev")) throw UsageError("--tissue-model water-bone needs --kev");
    return Attenuation::water_bone_kev(*o.number("--kev"));
  }
  if (model != "water") throw UsageError("--tissue-model must be water or water-bone");
  if (o.has("--kev")) return Attenuation::water_linear_kev(*o.number("--kev"));
  if (o.has("--mu-water")) return Attenuation::water_linear(*o.number("--mu-water"));
  return std::nullopt;
}

json grid_json(const VolumeGrid& g) {
  json dir = json::array();
  for (int a = 0; a < 3; ++a) dir.push_back({g.direction[a].x, g.direction[a].y, g.direction[a].z});
  return {{"dims", {g.dims.x, g.dims.y, g.dims.z}},
          {"spacing_mm", {g.spacing.x, g.spacing.y, g.spacing.z}},
          {"origin_lps_mm", {g.origin.x, g.origin.y, g.origin.z}},
          {"direction_columns", dir}};
}

// A file's text, at most `limit` bytes (a spec may be 1 MiB with devices): a bigger file or
// one that never ends (a FIFO, /dev/zero) is refused, not read.
std::string read_capped(const std::string& path, std::size_t limit) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path + ": cannot read it");
  std::string text(limit + 1, '\0');
  in.read(text.data(), std::streamsize(text.size()));
  text.resize(std::size_t(in.gcount()));
  if (text.size() > limit)
    throw std::runtime_error(path + ": over " + std::to_string(limit) + " bytes");
  return text;
}

protocol::SessionSpec spec_file(const std::string& path) {
  try {
    return protocol::parse_session_spec(read_capped(path, protocol::kMaxDeviceControlBytes));
  } catch (const protocol::ProtocolError& e) {
    throw std::runtime_error(path + ": " + e.what());
  }
}

// The flags that are spec fields, over the spec's own.
void flags_over(protocol::SessionSpec& s, const Options& o, const std::string& method) {
  if (auto v = o.number("--primary-angle")) s.pose.primary_deg = v;
  if (auto v = o.number("--secondary-angle")) s.pose.secondary_deg = v;
  if (auto v = o.number("--sid")) s.pose.sid_mm = v;
  if (auto v = o.number("--sod")) s.pose.sod_mm = v;
  if (auto t = o.vec3("--table")) s.pose.table_mm = std::array<double, 3>{t->x, t->y, t->z};
  if (auto d = o.pair("--detector-size")) s.detector.width_mm = d->x, s.detector.height_mm = d->y;
  if (auto p = o.pair("--detector-pixels")) {
    if (p->x != std::floor(p->x) || p->y != std::floor(p->y) || p->x < 1 || p->y < 1 ||
        p->x > 8192 || p->y > 8192)
      throw UsageError("--detector-pixels: whole numbers in 1..8192");
    s.detector.cols = int(p->x), s.detector.rows = int(p->y);
  }
  if (o.has("--method") && method != "trilinear-ref" && method != "analytic") s.method = method;
  if (o.has("--radiograph")) s.radiograph = true;
  if (auto f = o.number("--fps")) {
    if (*f < 1 || *f > 60) throw UsageError("--fps: 1..60 frames per second");
    s.fps = f;
  }
  if (auto file = o.str("--devices")) {
    protocol::SessionSpec d = spec_file(*file);
    if (!d.devices || d.volume || d.method || d.fps || d.beam.kvp)
      throw std::runtime_error(*file + ": expected {\"devices\": [...]} and nothing else");
    s.devices = d.devices;
  }
}

// A sweep as one DICOM run: the window fixed at the first frame (or --window), one pulse a
// frame at the state's tube, the dose from the simulation's model.
class RunWriter {
 public:
  RunWriter(const sim::SessionState& s, DisplayOptions display, dicom::Identity identity)
      : state_(s), display_(display), identity_(std::move(identity)) {
    display_.bits = 16;
    if (identity_.study_uid.empty()) identity_.study_uid = dicom::new_uid();  // the RDSR's too
  }
  void add(const Image& p, const Projection& proj, const CArmPose& pose) {
    dicom::Run& r = run_;
    if (r.frames.empty()) {
      const DisplayWindow w = display_window(p, display_);
      display_.window_lo = w.lo;
      display_.window_hi = w.hi;
      sim::SessionState first = state_;
      first.pose = pose;
      r = sim::run_header(first, proj, w.lo, w.hi);
      r.identity = identity_;
      const std::time_t now = std::time(nullptr);
      std::tm tm{};
      gmtime_r(&now, &tm);
      char date[16], time[16];
      std::strftime(date, sizeof date, "%Y%m%d", &tm);
      std::strftime(time, sizeof time, "%H%M%S", &tm);
      r.date = date;
      r.time = time;
      r.description = "Sweep (fluoro render)";
      r.software_version = "fluoro render";
    }
    dicom::RunFrame f;
    f.pixels =
        std::make_shared<const std::vector<std::uint16_t>>(display_u16(display_image(p, display_)));
    f.time_ms = 1000.0 * double(r.frames.size()) / state_.fps;
    f.primary_deg = pose.primary_deg;
    f.secondary_deg = pose.secondary_deg;
    r.frames.push_back(std::move(f));
    state_.pose = pose;
    exposed_ += meter_.pulse(state_, 1);
  }
  void write(const std::string& path) {
    const auto dose = meter_.totals();
    run_.air_kerma_mgy = dose.air_kerma_ugy / 1000;
    run_.dap_gy_cm2 = dose.dap_ugy_cm2 / 1e6;
    dicom::write_run_file(run_, path);
    std::cout << path << ": DICOM XA, " << run_.frames.size() << " frames\n";
  }
  // The sweep's dose as an RDSR: one acquisition event (the pulses of the run), in the units of
  // TID 10001 (Gy m^2, Gy), the run's patient and study.
  void write_rdsr(const std::string& path) const {
    if (run_.frames.empty()) throw UsageError("--rdsr: the sweep has no frames");
    dicom::DoseReport d;
    d.identity = identity_;
    d.software_version = "fluoro render";
    d.date = run_.date;
    d.time = run_.time;
    d.started = run_.date + run_.time;
    d.ended = d.started;
    dicom::DoseEvent e;
    e.acquisition = true;
    e.started = d.started;
    e.dap_gy_m2 = exposed_.dap_ugy_cm2 * 1e-10;
    e.dose_rp_gy = exposed_.air_kerma_ugy * 1e-6;
    e.primary_deg = run_.frames.front().primary_deg;
    e.primary_end_deg = run_.frames.back().primary_deg;
    e.secondary_deg = run_.frames.front().secondary_deg;
    e.secondary_end_deg = run_.frames.back().secondary_deg;
    e.kvp = state_.tube.kvp;
    e.ma = state_.tube.ma;
    e.pulse_ms = state_.tube.pulse_ms;
    e.pulse_rate_hz = state_.fps;
    e.duration_s = exposed_.time_s;
    e.pulses = exposed_.pulses;
    e.sid_mm = state_.pose.sid_mm;
    e.sod_mm = state_.pose.sod_mm;
    d.events = {e};
    d.dap_total_gy_m2 = d.acquisition_dap_gy_m2 = e.dap_gy_m2;
    d.dose_rp_total_gy = d.acquisition_dose_rp_gy = e.dose_rp_gy;
    d.acquisition_time_s = e.duration_s;
    d.radiographic_frames = e.pulses;
    const std::string bytes = dicom::write_rdsr(d);
    std::ofstream f(path, std::ios::binary);
    f.write(bytes.data(), std::streamsize(bytes.size()));
    if (!f.flush()) throw std::runtime_error(path + ": cannot write it");
    std::cout << path << ": DICOM X-Ray Radiation Dose SR, " << e.pulses << " pulses\n";
  }

 private:
  sim::SessionState state_;
  DisplayOptions display_;
  dicom::Identity identity_;
  sim::ExposureMeter meter_;
  sim::ExposureMeter::Exposed exposed_;
  dicom::Run run_;
};

struct Anatomy {  // the phantom's, as fluorod's volume entry has it (sim::with_anatomy)
  std::optional<RespiratoryAnatomy> lungs;
  std::optional<CardiacAnatomy> heart;
};

}  // namespace

int cmd_render(const Options& o) {
  o.allow_only({"--volume",
                "--series",
                "--phantom",
                "--dims",
                "--spacing",
                "--implant",
                "--spec",
                "--primary-angle",
                "--secondary-angle",
                "--sid",
                "--sod",
                "--isocenter",
                "--table",
                "--detector-size",
                "--detector-pixels",
                "--sweep",
                "--method",
                "--step",
                "--mu-water",
                "--kev",
                "--tissue-model",
                "--quantity",
                "--out",
                "--bits",
                "--rays-per-voxel",
                "--refine-tolerance",
                "--radiograph",
                "--window",
                "--devices",
                "--fps",
                "--frame",
                "--runs-identity",
                "--rdsr"});
  const auto out = o.str("--out");
  if (!out) throw UsageError("--out FILE is required");
  protocol::SessionSpec spec;
  if (auto file = o.str("--spec")) spec = spec_file(*file);
  // A spec's volume is a server's id; here the volume is a file or the phantom.
  const bool phantom_named = spec.volume == "phantom";
  if (spec.volume && !phantom_named && !o.has("--volume"))
    throw UsageError("the spec names volume '" + protocol::printable(*spec.volume) +
                     "', a server's id: give its file with --volume PATH");
  const bool phantom = o.has("--phantom") || (phantom_named && !o.has("--volume"));
  if (phantom == o.has("--volume"))
    throw UsageError("give exactly one of --volume PATH or --phantom");
  if (spec.subtraction && *spec.subtraction != protocol::Subtraction::off)
    throw UsageError("the spec's subtraction needs a session's mask: leave it off here");
  if (spec.effects.temporal_filter.value_or(0) > 0 && !o.has("--sweep"))
    throw UsageError(
        "the spec's effects.temporal_filter filters a run: give --sweep (its first frame starts "
        "the filter), or leave it 0 here");

  const std::string method_name = o.str("--method").value_or(spec.method.value_or("raymarch"));
  const bool cpu_ref = method_name == "trilinear-ref" || method_name == "analytic";
  flags_over(spec, o, method_name);
  const std::optional<Attenuation> reference = reference_model(o);

  // The state as a session would start from this spec (fluorod's defaults; the phantom's
  // anatomy), checked before any slow loading: a bad angle fails at once.
  Phantom shapes;
  PhantomOptions po;
  po.implant = o.has("--implant");
  Anatomy anatomy;
  if (phantom) {
    shapes = Phantom::thorax(po);
    anatomy = {shapes.respiratory_anatomy(), shapes.cardiac_anatomy()};
  }
  sim::SessionState s;
  sim::with_anatomy(s, anatomy);
  try {
    s = sim::merged(s, spec);
  } catch (const InvalidSetting& e) {
    throw std::runtime_error(e.field() + ": " + e.what());
  }
  s.pose.isocenter = o.vec3("--isocenter");
  if (cpu_ref && s.devices)
    throw UsageError("--devices renders with the GPU methods, not " + method_name);
  if (cpu_ref && s.moving_patient())
    throw UsageError(method_name + " takes the CT as it lies: leave the motion off");
  if (cpu_ref && s.tube.polychromatic)
    throw UsageError(method_name + " renders one energy: leave beam.polychromatic off");

  Phantom unused;
  auto volume = std::make_shared<Volume>(
      phantom ? phantom_volume(o, unused)
              : load_volume(*o.str("--volume"), o.str("--series").value_or("")));
  if (method_name == "analytic") {
    if (!phantom) throw UsageError("--method analytic needs --phantom");
    if (reference && reference->model() != Attenuation::Model::water_linear)
      throw UsageError("--method analytic needs the water tissue model");
  }
  std::unique_ptr<Renderer> renderer;
  int vid = 0;
  if (!cpu_ref) {
    renderer = std::make_unique<Renderer>();
    vid = renderer->add_volume(volume);
    std::cerr << "GL_RENDERER: " << renderer->gl_renderer() << " (" << renderer->egl_platform()
              << ")\n";
  }
  // The method's tuning, and a reference model in place of the beam's attenuation.
  auto tune = [&](RenderSettings& rs) {
    rs.step = o.number("--step").value_or(0.0);
    rs.rays_per_voxel = o.number("--rays-per-voxel").value_or(0.0);
    rs.refine_tolerance = o.number("--refine-tolerance").value_or(0.0);
    if (reference) {
      if (rs.beam.table)
        throw UsageError(
            "a reference model (--mu-water, --kev) renders one energy: "
            "leave beam.polychromatic off");
      rs.attenuation = *reference;
    }
  };
  const Quantity quantity = quantity_from_string(o.str("--quantity").value_or("display"));
  DisplayOptions display;
  display.radiograph = s.display.radiograph;
  display.bits = o.integer("--bits").value_or(8);
  const auto window = o.pair("--window");
  // A .dcm out is one DICOM XA multi-frame run of the whole sweep, not a file per frame.
  const bool dcm = lower_ext(*out) == ".dcm";
  if (dcm && quantity != Quantity::display)
    throw UsageError("--out .dcm holds display images: leave --quantity at display");
  const auto rdsr = o.str("--rdsr");
  if (rdsr && !dcm) throw UsageError("--rdsr: give --out RUN.dcm too (the report is the run's)");
  // The CT's patient only when asked (as fluorod --runs-identity); refused tags say why.
  const std::string who = o.str("--runs-identity").value_or("anonymous");
  if (who != "anonymous" && who != "patient")
    throw UsageError("--runs-identity: 'anonymous' or 'patient'");
  std::string refused;
  const auto identity = sim::run_identity(volume->patient, who == "patient", &refused);
  if (!refused.empty())
    std::cerr << "--runs-identity patient: the CT's tags are not used (" << refused
              << "); the run is anonymous\n";
  else if (who == "patient" && volume->patient.empty() && dcm)
    std::cerr << "--runs-identity patient: " << volume->name
              << " names no patient (not DICOM, or its files disagree); the run is anonymous\n";
  RunWriter run(s, display, identity.value_or(dicom::Identity{}));

  double from = s.pose.primary_deg, to = s.pose.primary_deg;
  int count = 1;
  if (auto sw = o.str("--sweep")) {
    double a, b;
    int n;
    char tail;
    if (std::sscanf(sw->c_str(), "%lf:%lf:%d%c", &a, &b, &n, &tail) != 3 || n < 1 || n > 10000 ||
        !std::isfinite(a) || !std::isfinite(b) || std::abs(a) > 180 || std::abs(b) > 180)
      throw UsageError("--sweep: expected FROM:TO:COUNT within +-180 degrees, e.g. -30:30:7");
    from = a, to = b, count = n;
  }
  // The first frame's number: its noise (with effects.noise_seed, a session's frame N's) and its
  // time, (N - 1) / fps.
  const int first = o.integer("--frame").value_or(1);
  if (first < 1) throw UsageError("--frame: a frame number from 1");
  const glm::dvec3 centre = volume->grid.box_centre_lps();
  sim::TemporalFilter history;  // a sweep is a run: effects.temporal_filter filters it in order
  for (int k = 0; k < count; ++k) {
    s.pose.primary_deg = count > 1 ? from + (to - from) * k / (count - 1) : from;
    const std::uint64_t number = std::uint64_t(first) + std::uint64_t(k);
    const sim::FrameTime at{double(number - 1) / s.fps, number};
    sim::Frame f;
    if (cpu_ref) {
      f.plan = sim::plan_frame(s, centre, sim::Physiology{}.at(s, at.t_s), nullptr, {}, at.t_s);
      tune(f.plan.settings);
      const Attenuation att = reference ? *reference
                              : method_name == "analytic"
                                  ? Attenuation::water_linear_kev(sim::spectrum(s.tube)->mean_kev())
                                  : f.plan.settings.attenuation;
      f.plan.settings.attenuation = att;
      const auto t = std::chrono::steady_clock::now();
      f.render.line_integral = method_name == "analytic"
                                   ? render_analytic(shapes, f.plan.projection, att.mu_water())
                                   : render_trilinear_reference(*volume, f.plan.projection, att);
      f.render.render_ms =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
      f.exposure = sim::expose(s, sim::pulse_dose(s), f.render.line_integral);
    } else {
      f = sim::render_frame(*renderer, vid, s, centre, at, tune);
    }
    const sim::FramePlan& plan = f.plan;
    const RenderResult& timing = f.render;  // its times and step (its image is developed)
    const DoseRate pulse = f.exposure.pulse;
    sim::Developed d =
        sim::develop(std::move(f.render.line_integral), s, f.exposure, number, &history);
    DisplayOptions shown = display;
    if (window) {
      shown.window_lo = window->x, shown.window_hi = window->y;
    } else {
      shown.window_lo = d.window_lo, shown.window_hi = d.window_hi;
    }
    if (dcm) {
      run.add(d.image, plan.projection, s.pose);
      std::cout << *out << " frame " << k + 1 << "  " << method_name << "  primary "
                << s.pose.primary_deg << "  " << timing.render_ms << " ms\n";
      continue;
    }
    const std::string path = frame_path(*out, k, count);
    write_image(path, d.image, quantity, shown);
    const Projection& proj = plan.projection;
    const auto m = proj.matrix();
    json side = {
        {"method", method_name},
        {"step_voxels", timing.step},
        {"quantity", o.str("--quantity").value_or("display")},
        {"volume", volume->name},
        {"grid", grid_json(volume->grid)},
        {"frame", number},
        // The spec this frame is of (what POST /v1/render takes), and what rendered it.
        {"spec", json::parse(protocol::to_json(sim::spec_of(s), protocol::Unset::null))},
        {"attenuation",
         (reference ? "reference model: " : "the beam's: ") + plan.settings.attenuation.describe()},
        {"source_lps_mm", {proj.source.x, proj.source.y, proj.source.z}},
        {"detector",
         {{"centre_lps_mm",
           {proj.detector_centre.x, proj.detector_centre.y, proj.detector_centre.z}},
          {"u", {proj.u.x, proj.u.y, proj.u.z}},
          {"v", {proj.v.x, proj.v.y, proj.v.z}}}},
        {"projection_matrix",
         {{m[0], m[1], m[2], m[3]}, {m[4], m[5], m[6], m[7]}, {m[8], m[9], m[10], m[11]}}},
        {"projection_matrix_convention",
         "LPS mm -> continuous pixel (column, row); integers are pixel centres, row 0 at the top"},
        {"pulse_dose",
         {{"air_kerma_mgy", pulse.kerma_irp_ugy / 1000}, {"dap_gy_cm2", pulse.dap_ugy_cm2 / 1e6}}},
        {"timings_ms", {{"render", timing.render_ms}, {"readback", timing.readback_ms}}},
        {"gl_renderer", renderer ? renderer->gl_renderer() : "none (CPU)"},
    };
    if (!f.tips.empty()) {  // each tip's pixel, as a session's "tips" event gives it
      json t = json::array();
      for (const auto& p : f.tips) t.push_back({{"id", p.id}, {"px", p.px}});
      side["tips"] = t;
    }
    std::ofstream(json_path(path)) << side.dump(2) << "\n";
    std::cout << path << "  " << method_name << "  primary " << s.pose.primary_deg << "  "
              << timing.render_ms << " ms\n";
  }
  if (dcm) run.write(*out);
  if (rdsr) run.write_rdsr(*rdsr);
  return 0;
}

}  // namespace fluoro::cli
