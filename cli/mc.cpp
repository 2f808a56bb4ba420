// `fluoro mc`: the photon Monte Carlo (renderer/monte_carlo.h) of one view, or the table of
// scatter-to-primary ratios behind water slabs that docs/PHYSICS.md quotes, each beside the
// renderer's scatter model (scatter.h, estimate_scatter).
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "commands.h"
#include "fluoro/renderer/detector.h"
#include "fluoro/renderer/image_io.h"
#include "fluoro/renderer/monte_carlo.h"
#include "fluoro/renderer/volume_io.h"

namespace fluoro::cli {
namespace {

// A bar on stderr once a run has taken two seconds: the share done and the time left.
class ProgressBar {
 public:
  explicit ProgressBar(std::string what) : what_(std::move(what)) {}
  ~ProgressBar() {
    if (shown_) std::fputc('\n', stderr);
  }
  ProgressBar(const ProgressBar&) = delete;
  ProgressBar& operator=(const ProgressBar&) = delete;
  void operator()(double done) {
    const double s = std::chrono::duration<double>(Clock::now() - start_).count();
    if (s < 2.0) return;
    shown_ = true;
    constexpr int kWidth = 30;
    const int filled = int(std::lround(done * kWidth));
    const double left = done > 0 ? s * (1 - done) / done : 0;
    std::fprintf(stderr, "\r%s [%-*s] %3.0f %%  %.0f s, %.0f s left ", what_.c_str(), kWidth,
                 std::string(std::size_t(filled), '#').c_str(), 100 * done, s, left);
    std::fflush(stderr);
  }

 private:
  using Clock = std::chrono::steady_clock;
  std::string what_;
  Clock::time_point start_ = Clock::now();
  bool shown_ = false;
};

Spectrum beam_of(const Options& o) {
  if (auto kev = o.number("--kev")) {
    if (o.has("--kvp") || o.has("--al-mm") || o.has("--cu-mm"))
      throw UsageError("--kev is one energy: not with --kvp, --al-mm or --cu-mm");
    if (*kev < 10 || *kev > 150) throw UsageError("--kev must be in 10..150");
    return Spectrum::monochromatic(*kev);
  }
  TubeSettings t;
  t.kvp = o.number("--kvp").value_or(t.kvp);
  t.al_mm = o.number("--al-mm").value_or(t.al_mm);
  t.cu_mm = o.number("--cu-mm").value_or(t.cu_mm);
  try {
    return Spectrum::tube(t);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("the beam: ") + e.what());
  }
}

McSettings settings_of(const Options& o) {
  McSettings m;
  if (auto n = o.number("--photons")) {
    if (*n < kMcMinPhotons || *n > kMcMaxPhotons)
      throw UsageError("--photons must be in 1e3..1e10 (got " + *o.str("--photons") + ")");
    m.photons = *n;
  }
  if (auto s = o.integer("--seed")) {
    if (*s < 0) throw UsageError("--seed must be >= 0");
    m.seed = std::uint64_t(*s);
  }
  if (auto t = o.integer("--threads")) {
    if (*t < 0 || *t > 256) throw UsageError("--threads must be in 0..256 (0: every core)");
    m.threads = *t;
  }
  if (auto f = o.pair("--field")) {
    if (!(f->x > 0 && f->y > 0)) throw UsageError("--field: both sides must be > 0 mm");
    m.field_w_mm = f->x, m.field_h_mm = f->y;
  }
  if (o.has("--count-photons")) m.score = McScore::photons;
  if (auto r = o.number("--grid-ratio")) {
    if (*r < 0 || *r > 100) throw UsageError("--grid-ratio must be in 0..100");
    m.grid.ratio = *r;
  }
  return m;
}

Projection projection_of(const Options& o, glm::dvec3 default_iso, double default_sod) {
  CArmPose pose;
  pose.primary_deg = o.number("--primary-angle").value_or(0);
  pose.secondary_deg = o.number("--secondary-angle").value_or(0);
  pose.sid_mm = o.number("--sid").value_or(1000);
  pose.sod_mm = o.number("--sod").value_or(default_sod);
  pose.isocenter = o.vec3("--isocenter");
  Detector det{300, 300, 32, 32};
  if (auto d = o.pair("--detector-size")) det.width_mm = d->x, det.height_mm = d->y;
  if (auto p = o.pair("--detector-pixels")) {
    if (p->x != std::floor(p->x) || p->y != std::floor(p->y) || p->x < 1 || p->y < 1 ||
        p->x > kMcMaxPixels || p->y > kMcMaxPixels)
      throw UsageError("--detector-pixels: whole numbers in 1..1024");
    det.cols = int(p->x), det.rows = int(p->y);
  }
  try {
    validate(pose);
    validate(det);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  return Projection::from(pose, det, default_iso);
}

// A water slab of `t` mm across the beam of a view at 0, 0 (its axis y), 500 x 500 mm, centred
// on the isocentre; its exit face `gap` mm before the detector.
constexpr double kSlabSideMm = 500, kGapMm = 20;
Volume water_slab(double t) {
  if (!(t >= 1 && t <= 500)) throw UsageError("--water-slab must be in 1..500 mm");
  return slab_volume({kSlabSideMm, t, kSlabSideMm}, {25, std::min(5.0, t), 25}, 0);
}

nlohmann::json summary(const McResult& r, double share) {
  return {{"histories", r.histories},
          {"seconds", r.seconds},
          {"interactions", r.interactions},
          {"scored", r.scored},
          {"spr_open", central_spr(r.open, share)},
          {"spr_grid", central_spr(r.grid, share)},
          {"central_share", share}};
}

// The renderer's scatter model against the Monte Carlo on this view (monte_carlo.h,
// check_scatter_model), with or without the grid.
int against_model(const Options& o, const Volume& v, const Projection& p, const Spectrum& s,
                  const McSettings& m) {
  if (o.has("--field")) throw UsageError("--vs-model: the field is the whole detector");
  const bool grid = o.has("--with-grid");
  ScatterCheck c;
  {
    ProgressBar bar("mc");
    c = check_scatter_model(v, p, s, m, grid, [&](double f) { bar(f); });
  }
  const ScatterKernel& k = c.model_kernel;
  char frame[96] = "";
  if (grid)
    std::snprintf(frame, sizeof frame, " (a frame's, with the lamellae's penetration: %.3f)",
                  c.frame_spr);
  std::printf(
      "%s: water-equivalent %.0f mm, air gap %.0f mm; SPR model %.3f, Monte Carlo %.3f "
      "(model / MC %.2f)%s; kernel fitted %.0f mm (model %.0f and %.0f mm, %.2f wide); total "
      "image MAPE %.2f %% (MC noise %.2f %%), ZNCC %.4f, SSIM %.4f; %.3g photons in %.0f s\n",
      grid ? "behind the grid's geometry" : "no grid", c.water_mm, c.gap_mm, c.model_spr, c.mc_spr,
      c.model_spr / c.mc_spr, frame, c.fit_sigma_mm, k.narrow_mm, k.wide_mm, k.wide_share,
      100 * c.mape, 100 * c.mc_noise, c.zncc, c.ssim, c.mc.histories, c.mc.seconds);
  const nlohmann::json j = {{"grid", grid},
                            {"water_mm", c.water_mm},
                            {"gap_mm", c.gap_mm},
                            {"model_spr", c.model_spr},
                            {"frame_spr", c.frame_spr},
                            {"mc_spr", c.mc_spr},
                            {"fit_sigma_mm", c.fit_sigma_mm},
                            {"model_kernel_mm", {k.narrow_mm, k.wide_mm}},
                            {"model_kernel_wide_share", k.wide_share},
                            {"mape", c.mape},
                            {"mc_noise", c.mc_noise},
                            {"zncc", c.zncc},
                            {"ssim", c.ssim},
                            {"histories", c.mc.histories},
                            {"seconds", c.mc.seconds}};
  if (auto out = o.str("--out")) {
    std::filesystem::create_directories(*out);
    const DisplayOptions raw;
    write_image(*out + "/primary.tif", c.primary, Quantity::line_integral, raw);
    write_image(*out + "/mc-total.tif", c.mc_total, Quantity::line_integral, raw);
    write_image(*out + "/model-total.tif", c.model_total, Quantity::line_integral, raw);
    std::ofstream(*out + "/vs-model.json") << j.dump(2) << "\n";
  }
  if (auto path = o.str("--json")) std::ofstream(*path) << j.dump(2) << "\n";
  return 0;
}

int one_view(const Options& o) {
  const Spectrum s = beam_of(o);
  McSettings m = settings_of(o);
  Volume v;
  double sod = 750;
  if (auto t = o.number("--water-slab")) {
    v = water_slab(*t);
    sod = o.number("--sid").value_or(1000) - *t / 2 - kGapMm;
  } else if (o.has("--phantom")) {
    Phantom ph;
    v = phantom_volume(o, ph, kMcMaxVoxels);
  } else if (auto path = o.str("--volume")) {
    v = load_volume(*path, o.str("--series").value_or(""));
  } else {
    throw UsageError("fluoro mc: give --phantom, --volume PATH, --water-slab MM or --spr-table");
  }
  const Projection p = projection_of(o, v.grid.box_centre_lps(), sod);
  if (o.has("--vs-model")) return against_model(o, v, p, s, m);
  McResult r;
  {
    ProgressBar bar("mc");
    r = monte_carlo(v, p, s, m, [&](double f) { bar(f); });
  }
  // The SPR over the central quarter of the field (half of it by side), where the ABC measures
  // and the scatter model's SPR holds (detector.h, ScatterModel).
  const double field = m.field_w_mm > 0 ? m.field_w_mm : p.detector.width_mm;
  const double share = 0.5 * field / p.detector.width_mm;
  nlohmann::json j = summary(r, share);
  j["mean_kev"] = s.mean_kev();
  std::printf(
      "%.3g histories in %.1f s (%.2f M/s), %.3g interactions; central SPR %.3f, "
      "behind a %.0f:1 grid %.3f\n",
      r.histories, r.seconds, r.histories / r.seconds / 1e6, double(r.interactions),
      double(j["spr_open"]), m.grid.ratio, double(j["spr_grid"]));
  if (auto path = o.str("--json")) std::ofstream(*path) << j.dump(2) << "\n";
  if (auto out = o.str("--out")) {
    std::filesystem::create_directories(*out);
    const DisplayOptions raw;  // line_integral: the values as they are, float32
    const std::vector<std::pair<const char*, const Image*>> files = {
        {"primary.tif", &r.open.primary},
        {"scatter.tif", &r.open.scatter},
        {"primary-sigma.tif", &r.open.primary_sigma},
        {"scatter-sigma.tif", &r.open.scatter_sigma},
        {"scatter-grid.tif", &r.grid.scatter}};
    for (const auto& [name, img] : files)
      write_image(*out + "/" + name, *img, Quantity::line_integral, raw);
    std::ofstream(*out + "/mc.json") << j.dump(2) << "\n";
    std::printf("%s: primary, scatter (and their sigma), scatter-grid .tif, mc.json\n",
                out->c_str());
  }
  return 0;
}

// The table: SPR behind 100, 200 and 300 mm of water at 60, 80 and 100 kVp, 100 x 100 and
// 300 x 300 mm fields at the detector, without and behind the grid, beside the model's.
int spr_table(const Options& o) {
  const McSettings base = settings_of(o);
  const double sid = o.number("--sid").value_or(1000);
  nlohmann::json rows = nlohmann::json::array();
  const std::vector<double> kvps = {60, 80, 100}, thick = {100, 200, 300}, fields = {100, 300};
  std::printf(
      "| kVp | water mm | field mm | MC SPR | model SPR | model / MC | MC SPR, grid | "
      "model, grid | model / MC, grid |\n|---|---|---|---|---|---|---|---|---|\n");
  ProgressBar bar("spr-table");
  const double runs = double(kvps.size() * thick.size() * fields.size());
  int done = 0;
  for (double kvp : kvps)
    for (double t : thick)
      for (double field : fields) {
        const Volume v = water_slab(t);
        CArmPose pose;
        pose.sid_mm = sid;
        pose.sod_mm = sid - t / 2 - kGapMm;
        const Projection p = Projection::from(pose, Detector{300, 300, 30, 30}, {0, 0, 0});
        McSettings m = base;
        m.field_w_mm = m.field_h_mm = field;
        m.seed = base.seed + std::uint64_t(done);
        TubeSettings tube;
        tube.kvp = kvp;
        const McResult r =
            monte_carlo(v, p, Spectrum::tube(tube), m, [&](double f) { bar((done + f) / runs); });
        ++done;
        const double share = 0.5 * field / 300;  // the central quarter of the field
        const double mc = central_spr(r.open, share), mc_grid = central_spr(r.grid, share);
        const double model = slab_spr(t, kGapMm, field, false),
                     model_grid = slab_spr(t, kGapMm, field, true);
        std::printf("| %.0f | %.0f | %.0f | %.2f | %.2f | %.2f | %.3f | %.3f | %.2f |\n", kvp, t,
                    field, mc, model, model / mc, mc_grid, model_grid, model_grid / mc_grid);
        rows.push_back({{"kvp", kvp},
                        {"water_mm", t},
                        {"field_mm", field},
                        {"mc", summary(r, share)},
                        {"model_spr_open", model},
                        {"model_spr_grid", model_grid}});
      }
  if (auto path = o.str("--json")) std::ofstream(*path) << rows.dump(2) << "\n";
  if (auto plot = o.str("--plot")) {
    std::ostringstream d;  // one block per (kVp, field): thickness, MC, model
    for (double kvp : kvps)
      for (double field : fields) {
        for (const auto& r : rows)
          if (r["kvp"] == kvp && r["field_mm"] == field)
            d << double(r["water_mm"]) << " " << double(r["mc"]["spr_open"]) << " "
              << double(r["model_spr_open"]) << "\n";
        d << "\n\n";
      }
    run_gnuplot(*plot, d.str(),
                "set title 'Scatter-to-primary ratio behind water, no grid: Monte Carlo "
                "(points) and the model (lines)'\n"
                "set xlabel 'water (mm)'\nset ylabel 'SPR'\nset key left top\n"
                "names = '60kVp,100mm 60kVp,300mm 80kVp,100mm 80kVp,300mm 100kVp,100mm "
                "100kVp,300mm'\n"
                "plot for [i=0:5] dat index i using 1:2 with points pt 7 lc i+1 title "
                "word(names, i+1), for [i=0:5] dat index i using 1:3 with lines lc i+1 notitle\n");
  }
  return 0;
}

}  // namespace

int cmd_mc(const Options& o) {
  o.allow_only({"--phantom", "--dims",       "--spacing",   "--implant",       "--volume",
                "--series",  "--water-slab", "--spr-table", "--primary-angle", "--secondary-angle",
                "--sid",     "--sod",        "--isocenter", "--detector-size", "--detector-pixels",
                "--kvp",     "--al-mm",      "--cu-mm",     "--kev",           "--photons",
                "--seed",    "--threads",    "--field",     "--grid-ratio",    "--out",
                "--json",    "--plot",       "--vs-model",  "--with-grid",     "--count-photons"});
  const int scenes = int(o.has("--phantom")) + int(o.has("--volume")) + int(o.has("--water-slab")) +
                     int(o.has("--spr-table"));
  if (scenes > 1)
    throw UsageError("fluoro mc: one of --phantom, --volume, --water-slab or --spr-table");
  if (o.has("--spr-table"))
    for (const char* flag : {"--kvp", "--al-mm", "--cu-mm", "--kev", "--field", "--sod",
                             "--primary-angle", "--secondary-angle", "--isocenter",
                             "--detector-size", "--detector-pixels", "--vs-model", "--out"})
      if (o.has(flag))
        throw UsageError(std::string("--spr-table sets its own beams and geometry: not ") + flag);
  return o.has("--spr-table") ? spr_table(o) : one_view(o);
}

}  // namespace fluoro::cli
