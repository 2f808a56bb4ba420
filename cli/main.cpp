// fluoro: the command line. `fluoro render` renders one frame or a sweep of angles from a CT
// volume or the built-in phantom; `fluoro info` describes a volume; `fluoro phantom` writes the
// phantom to a file. Errors go to stderr with exit code 1 (2 for usage errors).
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <fstream>
#include <iostream>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "errors.h"
#include "fluoro/bench/bench.h"
#include "fluoro/dicom/run.h"
#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/attenuation.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image_io.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/reference.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/volume_io.h"
#include "options.h"
#include "session/devices.h"
#include "session/exposure.h"
#include "session/recorder.h"

namespace fluoro::cli {
namespace {

struct UsageError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

constexpr const char* kHelp = R"(fluoro: simulated X-ray (fluoroscopy) images from CT volumes

Usage:
  fluoro render (--volume PATH | --phantom) [options]   render one frame or a sweep
  fluoro info VOLUME [--series UID]                     dimensions, spacing, HU range, GPU bytes
  fluoro phantom --out FILE [--dims NxNxN] [--spacing X,Y,Z] [--implant] [--labels FILE]
  fluoro bench [--quick] [options]                      speed against error, with the peer
  fluoro bench-effects [--dims NxNxN] [--size N] [--frames N] [--images DIR] [--update-doc FILE]
                       [--data-dir DIR]                 the cost of each realism effect, on and off

Conventions: patient frame DICOM LPS (x -> patient left, y -> posterior, z -> superior), mm.
C-arm angles follow DICOM XA: primary LAO+ / RAO-, secondary CRA+ / CAU-, in degrees. At 0, 0
the view is AP with the tube under the table: the patient's right is on the image's left, the
head at the top. The isocentre defaults to the centre of the volume box.

Volume:
  --volume PATH           DICOM folder, .nii/.nii.gz, .nrrd/.nhdr or .mha/.mhd (HU)
  --series UID            the DICOM series to load when a folder holds several
  --phantom               the built-in analytic thorax phantom
  --dims NxNxN            phantom voxels (default 256x256x256 over a 360x360x330 mm field)
  --spacing X,Y,Z         phantom voxel spacing in mm (e.g. 0.7,0.7,5); with --dims both apply
  --implant               add a titanium pedicle screw to the phantom
Geometry:
  --primary-angle DEG     LAO (+) / RAO (-), -180..180 (default 0)
  --secondary-angle DEG   CRA (+) / CAU (-), -90..90 (default 0)
  --sid MM                source to detector distance (default 1100)
  --sod MM                source to isocentre distance (default 750)
  --isocenter X,Y,Z       LPS mm (default: centre of the volume box)
  --table X,Y,Z           table shift in LPS mm; moves the isocentre by -shift in the patient
  --detector-size WxH     mm (default 300x300)
  --detector-pixels CxR   columns x rows (default 512x512)
  --sweep FROM:TO:COUNT   render COUNT frames with the primary angle from FROM to TO
Method:
  --method M              seed | slices | raymarch | siddon | slices-cpu (default raymarch), or the CPU
                          references trilinear-ref | analytic (analytic: phantom only)
  --step VOXELS           sample spacing in voxels for raymarch / slices (default 0.5 / 1)
  --rays-per-voxel R      cast at most R rays per voxel across the beam and resample to the
                          detector (default: one ray per pixel)
  --refine-tolerance T    slices-cpu: every other ray first, the rest only where bilinear
                          interpolation would miss by more than T x p (default 0: every ray)
Attenuation (mu from HU):
  --mu-water PER_MM       mu = mu_water (1 + HU/1000), clamped at 0 (default 0.0206)
  --kev KEV               mu_water from xraylib at this effective energy
  --tissue-model M        water (default) | water-bone (xraylib water/cortical bone mixing;
                          needs --kev)
Output:
  --quantity Q            line-integral | intensity | display (default display)
  --out FILE              .png (display, 8/16 bit), .tif or .exr (float32 for line-integral
                          and intensity); a JSON sidecar FILE.json is written beside it.
                          .dcm: the whole sweep as one DICOM XA multi-frame run (16-bit display,
                          the window of its first frame)
  --fps N                 a .dcm run's cine rate (default 30)
  --runs-identity WHO     a .dcm run's patient: anonymous (default) or patient (a DICOM CT's
                          name, ID, birth date and sex, when its tags pass the checks)
  --bits 8|16             display bit depth (default 8)
  --devices FILE          interventional devices, {"devices": [...]} as a session spec gives them
                          (docs/PROTOCOL.md, "Devices"); the tips' pixels go in the sidecar
  --radiograph            display attenuating structures white (default: fluoroscopy, dark)
  --window LO,HI          display window on the line integral (default: automatic)
Bench (docs/BENCHMARKS.md):
  --quick                 a small sweep (< 2 min) whose numbers are checked for sanity
  --volumes LIST          phantom-NxNxN, head, chest, abdomen or paths (default: the paper's
                          sizes as phantoms, head, chest)
  --detectors LIST        N or COLSxROWS (default 256,512,1280x960)
  --methods LIST          rows to run (default all; see the table)
  --repeats N             timed frames after one warm-up (default 5)
  --pose A,B              primary, secondary angle (default 0,0)
  --json F --csv F --plot F.png --update-doc docs/BENCHMARKS.md   outputs
  --data-dir DIR          the folder holding ct/ (default $FLUORO_DATA_DIR or ../shared/data)
)";

const std::vector<std::string> kSwitches = {"--phantom", "--implant", "--radiograph", "--help",
                                            "--quick"};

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

Attenuation attenuation_from(const Options& o) {
  const std::string model = o.str("--tissue-model").value_or("water");
  if (o.has("--mu-water") && o.has("--kev")) throw UsageError("give --mu-water or --kev, not both");
  if (model == "water-bone") {
    if (!o.has("--kev")) throw UsageError("--tissue-model water-bone needs --kev");
    return Attenuation::water_bone_kev(*o.number("--kev"));
  }
  if (model != "water") throw UsageError("--tissue-model must be water or water-bone");
  if (o.has("--kev")) return Attenuation::water_linear_kev(*o.number("--kev"));
  return Attenuation::water_linear(o.number("--mu-water").value_or(0.0206));
}

Volume phantom_volume(const Options& o, Phantom& ph) {
  PhantomOptions po;
  po.implant = o.has("--implant");
  ph = Phantom::thorax(po);
  glm::ivec3 dims(0);
  glm::dvec3 spacing(0.0);
  if (auto d = o.vec3("--dims")) {
    for (int a = 0; a < 3; ++a) {
      if ((*d)[a] < 1 || (*d)[a] > 2048 || (*d)[a] != std::floor((*d)[a]))
        throw UsageError("--dims: each size must be a whole number in 1..2048");
      dims[a] = int((*d)[a]);
    }
  }
  if (auto s = o.vec3("--spacing")) {
    for (int a = 0; a < 3; ++a)
      if ((*s)[a] <= 0.0) throw UsageError("--spacing: must be > 0 mm on every axis");
    spacing = *s;
  }
  if (dims == glm::ivec3(0) && spacing == glm::dvec3(0.0)) dims = glm::ivec3(256);
  return ph.voxelize(Phantom::grid(dims, spacing));
}

nlohmann::json grid_json(const VolumeGrid& g) {
  nlohmann::json dir = nlohmann::json::array();
  for (int a = 0; a < 3; ++a) dir.push_back({g.direction[a].x, g.direction[a].y, g.direction[a].z});
  return {{"dims", {g.dims.x, g.dims.y, g.dims.z}},
          {"spacing_mm", {g.spacing.x, g.spacing.y, g.spacing.z}},
          {"origin_lps_mm", {g.origin.x, g.origin.y, g.origin.z}},
          {"direction_columns", dir}};
}

std::string lower_ext(const std::string& path) {
  const auto dot = path.find_last_of('.');
  const auto slash = path.find_last_of('/');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  std::string e = path.substr(dot);
  for (char& c : e) c = char(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

// A sweep as one DICOM run: the window fixed at the first frame (or --window), one pulse a
// frame at fluorod's default tube, the dose from fluorod's model.
class RunWriter {
 public:
  RunWriter(const CArmPose& pose, const Detector& det, const DisplayOptions& display, double fps,
            dicom::Identity identity)
      : display_(display), fps_(fps), identity_(std::move(identity)) {
    state_.pose = pose;
    state_.detector = det;
    state_.fps = fps;
    state_.radiograph = display.radiograph;
    display_.bits = 16;
  }
  void add(const Image& p, const Projection& proj, const CArmPose& pose) {
    dicom::Run& r = run_;
    if (r.frames.empty()) {
      const DisplayWindow w = display_window(p, display_);
      display_.window_lo = w.lo;
      display_.window_hi = w.hi;
      server::SessionState first = state_;
      first.pose = pose;
      r = server::run_header(first, proj, w.lo, w.hi);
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
    f.time_ms = 1000.0 * double(r.frames.size()) / fps_;
    f.primary_deg = pose.primary_deg;
    f.secondary_deg = pose.secondary_deg;
    r.frames.push_back(std::move(f));
    meter_.pulse(state_, 1);
  }
  void write(const std::string& path) {
    const auto dose = meter_.totals();
    run_.air_kerma_mgy = dose.air_kerma_ugy / 1000;
    run_.dap_gy_cm2 = dose.dap_ugy_cm2 / 1e6;
    dicom::write_run_file(run_, path);
    std::cout << path << ": DICOM XA, " << run_.frames.size() << " frames\n";
  }

 private:
  DisplayOptions display_;
  double fps_;
  dicom::Identity identity_;
  server::SessionState state_;
  server::ExposureMeter meter_;
  dicom::Run run_;
};

int cmd_render(const Options& o) {
  o.allow_only({"--volume",
                "--series",
                "--phantom",
                "--dims",
                "--spacing",
                "--implant",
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
                "--runs-identity"});
  if (o.has("--volume") == o.has("--phantom"))
    throw UsageError("give exactly one of --volume PATH or --phantom");
  const auto out = o.str("--out");
  if (!out) throw UsageError("--out FILE is required");

  CArmPose pose;
  pose.primary_deg = o.number("--primary-angle").value_or(0.0);
  pose.secondary_deg = o.number("--secondary-angle").value_or(0.0);
  pose.sid_mm = o.number("--sid").value_or(pose.sid_mm);
  pose.sod_mm = o.number("--sod").value_or(pose.sod_mm);
  pose.isocenter = o.vec3("--isocenter");
  pose.table_mm = o.vec3("--table").value_or(glm::dvec3(0.0));
  Detector det;
  if (auto s = o.pair("--detector-size")) det.width_mm = s->x, det.height_mm = s->y;
  if (auto p = o.pair("--detector-pixels")) {
    if (p->x != std::floor(p->x) || p->y != std::floor(p->y))
      throw UsageError("--detector-pixels: whole numbers");
    det.cols = int(p->x), det.rows = int(p->y);
  }
  validate(pose);  // before any slow loading: a bad angle fails at once
  validate(det);

  const std::string method_name = o.str("--method").value_or("raymarch");
  const bool cpu_ref = method_name == "trilinear-ref" || method_name == "analytic";
  RenderSettings settings;
  if (!cpu_ref) settings.method = method_from_string(method_name);
  settings.step = o.number("--step").value_or(0.0);
  settings.rays_per_voxel = o.number("--rays-per-voxel").value_or(0.0);
  settings.refine_tolerance = o.number("--refine-tolerance").value_or(0.0);
  settings.attenuation = attenuation_from(o);
  const Quantity quantity = quantity_from_string(o.str("--quantity").value_or("display"));
  DisplayOptions display;
  display.radiograph = o.has("--radiograph");
  display.bits = o.integer("--bits").value_or(8);
  if (auto w = o.pair("--window")) display.window_lo = w->x, display.window_hi = w->y;

  double from = pose.primary_deg, to = pose.primary_deg;
  int count = 1;
  if (auto s = o.str("--sweep")) {
    double a, b;
    int n;
    char tail;
    if (std::sscanf(s->c_str(), "%lf:%lf:%d%c", &a, &b, &n, &tail) != 3 || n < 1 || n > 10000 ||
        !std::isfinite(a) || !std::isfinite(b))
      throw UsageError("--sweep: expected FROM:TO:COUNT, e.g. -30:30:7");
    from = a, to = b, count = n;
  }

  // Devices as a session spec gives them ({"devices": [...]}, docs/PROTOCOL.md), made into tubes
  // the way fluorod makes them: the same image a session shows.
  std::vector<protocol::Device> devices;
  if (auto file = o.str("--devices")) {
    if (cpu_ref) throw UsageError("--devices renders with the GPU methods, not " + method_name);
    std::ifstream in(*file);
    if (!in) throw std::runtime_error(*file + ": cannot read it");
    const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    try {
      const protocol::SessionSpec spec = protocol::parse_session_spec(text);
      if (!spec.devices || spec.volume || spec.method || spec.fps || spec.beam.kvp)
        throw protocol::ProtocolError("", "expected {\"devices\": [...]} and nothing else");
      devices = *spec.devices;
      settings.devices.scene = server::device_scene(devices);
    } catch (const server::ApiError& e) {  // the converter's: its field is not in what()
      throw std::runtime_error(*file + ": " + e.field() + ": " + e.what());
    } catch (const std::exception& e) {
      throw std::runtime_error(*file + ": " + e.what());
    }
  }

  Phantom phantom;
  auto volume = std::make_shared<Volume>(
      o.has("--phantom") ? phantom_volume(o, phantom)
                         : load_volume(*o.str("--volume"), o.str("--series").value_or("")));
  if (method_name == "analytic") {
    if (!o.has("--phantom")) throw UsageError("--method analytic needs --phantom");
    if (settings.attenuation.model() != Attenuation::Model::water_linear)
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
  // A .dcm out is one DICOM XA multi-frame run of the whole sweep, not a file per frame.
  const bool dcm = lower_ext(*out) == ".dcm";
  if (dcm && quantity != Quantity::display)
    throw UsageError("--out .dcm holds display images: leave --quantity at display");
  const double fps = o.number("--fps").value_or(30.0);
  if (fps < 1 || fps > 60) throw UsageError("--fps: 1..60 frames per second");
  // The CT's patient only when asked (as fluorod --runs-identity); refused tags say why.
  const std::string who = o.str("--runs-identity").value_or("anonymous");
  if (who != "anonymous" && who != "patient")
    throw UsageError("--runs-identity: 'anonymous' or 'patient'");
  std::string refused;
  const auto identity = server::run_identity(volume->patient, who == "patient", &refused);
  if (!refused.empty())
    std::cerr << "--runs-identity patient: the CT's tags are not used (" << refused
              << "); the run is anonymous\n";
  else if (who == "patient" && volume->patient.empty() && dcm)
    std::cerr << "--runs-identity patient: " << volume->name
              << " names no patient (not DICOM, or its files disagree); the run is anonymous\n";
  RunWriter run(pose, det, display, fps, identity.value_or(dicom::Identity{}));
  for (int f = 0; f < count; ++f) {
    pose.primary_deg = count > 1 ? from + (to - from) * f / (count - 1) : from;
    const Projection proj = Projection::from(pose, det, volume->grid.box_centre_lps());
    RenderResult r;
    if (cpu_ref) {
      const auto t = std::chrono::steady_clock::now();
      r.line_integral = method_name == "analytic"
                            ? render_analytic(phantom, proj, settings.attenuation.mu_water())
                            : render_trilinear_reference(*volume, proj, settings.attenuation);
      r.render_ms =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
    } else {
      r = renderer->render(vid, proj, settings);
    }
    if (dcm) {
      run.add(r.line_integral, proj, pose);
      std::cout << *out << " frame " << f + 1 << "  " << method_name << "  primary "
                << pose.primary_deg << "  " << r.render_ms << " ms\n";
      continue;
    }
    const std::string path = frame_path(*out, f, count);
    write_image(path, r.line_integral, quantity, display);
    const auto m = proj.matrix();
    nlohmann::json side = {
        {"method", method_name},
        {"step_voxels", r.step},
        {"quantity", o.str("--quantity").value_or("display")},
        {"volume", volume->name},
        {"grid", grid_json(volume->grid)},
        {"attenuation", settings.attenuation.describe()},
        {"pose",
         {{"primary_deg", pose.primary_deg},
          {"secondary_deg", pose.secondary_deg},
          {"sid_mm", pose.sid_mm},
          {"sod_mm", pose.sod_mm},
          {"table_lps_mm", {pose.table_mm.x, pose.table_mm.y, pose.table_mm.z}}}},
        {"source_lps_mm", {proj.source.x, proj.source.y, proj.source.z}},
        {"detector",
         {{"width_mm", det.width_mm},
          {"height_mm", det.height_mm},
          {"cols", det.cols},
          {"rows", det.rows},
          {"centre_lps_mm",
           {proj.detector_centre.x, proj.detector_centre.y, proj.detector_centre.z}},
          {"u", {proj.u.x, proj.u.y, proj.u.z}},
          {"v", {proj.v.x, proj.v.y, proj.v.z}}}},
        {"projection_matrix",
         {{m[0], m[1], m[2], m[3]}, {m[4], m[5], m[6], m[7]}, {m[8], m[9], m[10], m[11]}}},
        {"projection_matrix_convention",
         "LPS mm -> continuous pixel (column, row); integers are pixel centres, row 0 at the top"},
        {"timings_ms", {{"render", r.render_ms}, {"readback", r.readback_ms}}},
        {"gl_renderer", renderer ? renderer->gl_renderer() : "none (CPU)"},
    };
    if (!devices.empty()) {  // each tip's pixel, as a session's "tips" event gives it
      nlohmann::json tips = nlohmann::json::array();
      for (const auto& t : server::tip_pixels(devices, proj))
        tips.push_back({{"id", t.id}, {"px", t.px}});
      side["tips"] = tips;
    }
    std::ofstream(json_path(path)) << side.dump(2) << "\n";
    std::cout << path << "  " << method_name << "  primary " << pose.primary_deg << "  "
              << r.render_ms << " ms\n";
  }
  if (dcm) run.write(*out);
  return 0;
}

int cmd_info(const Options& o) {
  o.allow_only({"--series"});
  if (o.positional().size() != 1) throw UsageError("usage: fluoro info VOLUME [--series UID]");
  const std::string path = o.positional()[0];
  const Volume v = load_volume(path, o.str("--series").value_or(""));
  const auto& g = v.grid;
  const auto r = v.hu_range();
  std::printf("volume      %s\n", path.c_str());
  std::printf("dims        %d x %d x %d\n", g.dims.x, g.dims.y, g.dims.z);
  std::printf("spacing     %.4f x %.4f x %.4f mm\n", g.spacing.x, g.spacing.y, g.spacing.z);
  std::printf("origin      %.3f, %.3f, %.3f (LPS mm)\n", g.origin.x, g.origin.y, g.origin.z);
  for (int a = 0; a < 3; ++a)
    std::printf("axis %c      %+.4f, %+.4f, %+.4f (LPS)\n", "ijk"[a], g.direction[a].x,
                g.direction[a].y, g.direction[a].z);
  const glm::dvec3 c = g.box_centre_lps();
  std::printf("box centre  %.3f, %.3f, %.3f (LPS mm, the default isocentre)\n", c.x, c.y, c.z);
  std::printf("HU range    %d .. %d\n", r[0], r[1]);
  std::printf("GPU memory  %.1f MiB (16-bit texture)\n", v.gpu_bytes() / 1048576.0);
  return 0;
}

// The folder holding ct/: --data-dir, else $FLUORO_DATA_DIR, else ../shared/data.
std::string data_dir(const Options& o) {
  std::string data = "../shared/data";
  if (const char* d = std::getenv("FLUORO_DATA_DIR"); d && *d) data = d;
  return o.str("--data-dir").value_or(data);
}

int cmd_bench(const Options& o) {
  o.allow_only({"--quick", "--volumes", "--detectors", "--methods", "--repeats", "--pose", "--json",
                "--csv", "--plot", "--update-doc", "--data-dir"});
  const std::string data = data_dir(o);
  bench::Config c = o.has("--quick") ? bench::quick_config(data) : bench::full_config(data);
  if (auto v = o.str("--volumes")) c.volumes = bench::split_list(*v);
  if (auto v = o.str("--detectors")) c.detectors = bench::split_list(*v);
  if (auto v = o.str("--methods")) c.methods = bench::split_list(*v);
  if (auto r = o.integer("--repeats")) {
    if (*r < 1 || *r > 1000) throw UsageError("--repeats must be in 1..1000");
    c.repeats = *r;
  }
  if (auto p = o.pair("--pose")) c.primary_deg = p->x, c.secondary_deg = p->y;
  c.json = o.str("--json").value_or("");
  c.csv = o.str("--csv").value_or("");
  c.plot = o.str("--plot").value_or("");
  c.update_doc = o.str("--update-doc").value_or("");
  c.read_volume = [](const std::string& path) { return load_volume(path); };
  c.write_volume = [](const Volume& v, const std::string& path) { write_volume(v, path); };
  return bench::run(c);
}

int cmd_bench_effects(const Options& o) {
  o.allow_only({"--dims", "--size", "--frames", "--images", "--update-doc", "--data-dir"});
  bench::EffectsConfig c;
  if (auto d = o.str("--dims")) {
    int x = 0, y = 0, z = 0;
    if (std::sscanf(d->c_str(), "%dx%dx%d", &x, &y, &z) != 3 || x < 8 || y < 8 || z < 8 ||
        x > 1024 || y > 1024 || z > 1024)
      throw UsageError("--dims must be NXxNYxNZ, 8..1024 each");
    c.phantom_dims = {x, y, z};
  }
  if (auto n = o.integer("--size")) {
    if (*n < 16 || *n > 4096) throw UsageError("--size must be in 16..4096");
    c.size = *n;
  }
  if (auto n = o.integer("--frames")) {
    if (*n < 1 || *n > 1000) throw UsageError("--frames must be in 1..1000");
    c.frames = *n;
  }
  c.images = o.str("--images").value_or("");
  c.update_doc = o.str("--update-doc").value_or("");
  c.chest_ct = data_dir(o) + "/ct/chest_ct_lidc_idri_0001";
  c.read_volume = [](const std::string& path) { return load_volume(path); };
  return bench::run_effects(c);
}

int cmd_phantom(const Options& o) {
  o.allow_only({"--out", "--dims", "--spacing", "--implant", "--labels"});
  const auto out = o.str("--out");
  if (!out) throw UsageError("--out FILE is required (.mha, .nii, .nii.gz, .nrrd)");
  Phantom ph;
  Volume v = phantom_volume(o, ph);
  write_volume(v, *out);
  std::printf("%s  %d x %d x %d  spacing %.4f x %.4f x %.4f mm\n", out->c_str(), v.grid.dims.x,
              v.grid.dims.y, v.grid.dims.z, v.grid.spacing.x, v.grid.spacing.y, v.grid.spacing.z);
  if (auto lp = o.str("--labels")) {
    const auto labels = ph.voxelize_labels(v.grid);
    Volume lv = v;
    lv.hu.assign(labels.begin(), labels.end());
    write_volume(lv, *lp);
    std::printf("%s  vessel labels (1..10: aorta segments and branches)\n", lp->c_str());
  }
  return 0;
}

}  // namespace
}  // namespace fluoro::cli

int main(int argc, char** argv) {
  using namespace fluoro::cli;
  std::vector<std::string> args(argv + 1, argv + argc);
  if (args.empty() || args[0] == "--help" || args[0] == "-h" || args[0] == "help") {
    std::fputs(kHelp, stdout);
    return args.empty() ? 2 : 0;
  }
  const std::string cmd = args[0];
  args.erase(args.begin());
  try {
    const Options o(args, kSwitches);
    if (o.has("--help")) {
      std::fputs(kHelp, stdout);
      return 0;
    }
    if (cmd == "render") return cmd_render(o);
    if (cmd == "info") return cmd_info(o);
    if (cmd == "phantom") return cmd_phantom(o);
    if (cmd == "bench") return cmd_bench(o);
    if (cmd == "bench-effects") return cmd_bench_effects(o);
    std::fprintf(
        stderr,
        "fluoro: unknown command '%s' (render, info, phantom, bench, bench-effects; see --help)\n",
        cmd.c_str());
    return 2;
  } catch (const UsageError& e) {
    std::fprintf(stderr, "fluoro %s: %s\n", cmd.c_str(), e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "fluoro %s: %s\n", cmd.c_str(), e.what());
    return 1;
  }
}
