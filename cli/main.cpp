// fluoro: the command line. `fluoro render` renders one frame or a sweep of angles from a CT
// volume or the built-in phantom; `fluoro info` describes a volume; `fluoro phantom` writes the
// phantom to a file. Errors go to stderr with exit code 1 (2 for usage errors).
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include "commands.h"
#include "fluoro/bench/bench.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/volume_io.h"
#include "options.h"

namespace fluoro::cli {
namespace {

constexpr const char* kHelp = R"(fluoro: simulated X-ray (fluoroscopy) images from CT volumes

Usage:
  fluoro render (--volume PATH | --phantom) [--spec FILE] [options]
                                                        render one frame or a sweep
  fluoro info VOLUME [--series UID]                     dimensions, spacing, HU range, GPU bytes
  fluoro phantom --out FILE [--dims NxNxN] [--spacing X,Y,Z] [--implant] [--labels FILE]
  fluoro bench [--quick] [options]                      speed against error, with the peer
  fluoro bench-effects [--dims NxNxN] [--size N] [--frames N] [--images DIR] [--update-doc FILE]
                       [--data-dir DIR] [--only EFFECT] the cost of each realism effect, on and off
  fluoro mc (--phantom | --volume PATH | --water-slab MM) [options]
                                                        the photon Monte Carlo of one view:
                                                        primary, scatter, SPR (docs/PHYSICS.md)
  fluoro mc --spr-table [--photons N] [--count-photons] [--json F] [--plot F.png]
                                                        SPR behind water slabs, with the model
  fluoro detector-qa [--pitch-mm P] [--kerma-ugy K] [--psf-px S] [--electronic E]
                     [--absorbed F] [--point-sampled] [--json F] [--plot F.png]
                                                        the detector chain's MTF, NNPS and DQE
                                                        (IEC 62220-1-1, RQA5)
  fluoro bench-stream [--sizes 512,1024] [--frames N] [--deg-per-s D] [--kbps N] [--fps F]
                      [--dims X,Y,Z] [--temporal-filter W] [--crf N]
                                                        a stream's bytes, SSIM and encode time:
                                                        JPEG against H.264, noise off and on

Conventions: patient frame DICOM LPS (x -> patient left, y -> posterior, z -> superior), mm.
C-arm angles follow DICOM XA: primary LAO+ / RAO-, secondary CRA+ / CAU-, in degrees. At 0, 0
the view is AP with the tube under the table: the patient's right is on the image's left, the
head at the top. The isocentre defaults to the centre of the volume box.

Spec (what a session streams, docs/PROTOCOL.md):
  --spec FILE             a session spec, as POST /v1/sessions and POST /v1/render take it:
                          beam, effects, devices, motion, display; the image is the frame a
                          session of that spec streams (the flags below that set a spec field
                          replace the file's). Without it, fluorod's defaults (80 kVp, no effects)
  --frame N               the first frame's number (default 1): its noise (effects.noise_seed)
                          and its time, (N - 1) / fps, for the motion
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
Reference attenuation models (mu from HU, in place of the spec's beam; default: the beam's):
  --mu-water PER_MM       mu = mu_water (1 + HU/1000), clamped at 0
  --kev KEV               mu_water from xraylib at this effective energy
  --tissue-model M        water | water-bone (xraylib water/cortical bone mixing; needs --kev)
Output:
  --quantity Q            line-integral | intensity | display (default display)
  --out FILE              .png (display, 8/16 bit), .tif or .exr (float32 for line-integral
                          and intensity); a JSON sidecar beside it, its extension replaced
                          (r.tif writes r.json).
                          .dcm: the whole sweep as one DICOM XA multi-frame run (16-bit display,
                          the window of its first frame)
  --fps N                 the spec's fps: a .dcm run's cine rate, the frames' times (default 30)
  --runs-identity WHO     a .dcm run's patient: anonymous (default) or patient (a DICOM CT's
                          name, ID, birth date and sex, when its tags pass the checks)
  --rdsr FILE             with a .dcm run: its dose as a DICOM X-Ray Radiation Dose SR (one
                          acquisition event of the sweep's pulses; the run's study)
  --bits 8|16             display bit depth (default 8)
  --devices FILE          interventional devices, {"devices": [...]} as a session spec gives them
                          (docs/PROTOCOL.md, "Devices"); the tips' pixels go in the sidecar
  --radiograph            display attenuating structures white (default: fluoroscopy, dark)
  --window LO,HI          display window on the line integral (default: automatic)
Monte Carlo (fluoro mc; the geometry flags above, default SID 1000, a 300 mm detector of
32 x 32 pixels):
  --photons N             histories, 1e3..1e10 (default 1e6; about 1.5 M/s on 2 cores)
  --kvp KV --al-mm MM --cu-mm MM   the tube (default 80 kVp, 2.5 mm Al, 0.1 mm Cu)
  --kev KEV               one energy instead
  --field WxH             the collimated field at the detector, mm (default: all of it)
  --grid-ratio R          the anti-scatter grid's ratio (default 15): both images are made
  --water-slab MM         a 500 x MM x 500 mm water slab, its exit 20 mm before the detector
  --seed N --threads N    the same seed gives the same images; 0 threads: every core
  --out DIR               primary, scatter (and their sigma), scatter-grid .tif and mc.json
  --count-photons         score a count per photon (default: its energy, as a flat panel)
  --vs-model              the renderer's scatter model against it, both counting photons: SPR,
                          the air gap, the kernel's width, MAPE, ZNCC and SSIM of the total
                          image (--with-grid: behind the grid's geometry)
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

const std::vector<std::string> kSwitches = {
    "--phantom",   "--implant",  "--radiograph", "--help",          "--quick",
    "--spr-table", "--vs-model", "--with-grid",  "--count-photons", "--point-sampled"};

}  // namespace

Volume phantom_volume(const Options& o, Phantom& ph, std::size_t max_voxels) {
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
  const VolumeGrid grid = Phantom::grid(dims, spacing);
  if (grid.voxel_count() > max_voxels)
    throw UsageError("--dims/--spacing: " + std::to_string(grid.voxel_count()) +
                     " voxels, over this command's " + std::to_string(max_voxels));
  return ph.voxelize(grid);
}

void run_gnuplot(const std::string& png, const std::string& data, const std::string& script) {
  if (std::system("command -v gnuplot > /dev/null 2>&1") != 0)
    throw std::runtime_error("--plot: gnuplot is not installed (Debian gnuplot-nox)");
  const std::string dat = png + ".dat", gp = png + ".gp";
  std::ofstream(dat) << data;
  std::ofstream(gp) << "set terminal pngcairo size 900,560\nset output '" << png << "'\ndat = '"
                    << dat << "'\n"
                    << script;
  if (std::system(("gnuplot '" + gp + "'").c_str()) != 0)
    throw std::runtime_error("--plot: gnuplot failed on " + gp);
  std::filesystem::remove(dat);
  std::filesystem::remove(gp);
}

namespace {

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
  o.allow_only(
      {"--dims", "--size", "--frames", "--images", "--update-doc", "--data-dir", "--only"});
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
  c.only = o.str("--only").value_or("");
  if (!c.only.empty() && !(c.images.empty() && c.update_doc.empty()))
    throw UsageError("--only measures part of the table: not with --images or --update-doc");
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
    if (cmd == "bench-stream") return cmd_bench_stream(o);
    if (cmd == "mc") return cmd_mc(o);
    if (cmd == "detector-qa") return cmd_detector_qa(o);
    std::fprintf(stderr,
                 "fluoro: unknown command '%s' (render, info, phantom, mc, bench, bench-effects, "
                 "bench-stream; see --help)\n",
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
