// The sweep: volumes x detectors x rows (method + quality setting), each timed after a warm-up
// frame and judged against the trilinear reference of the same volume and pose.
#include <unistd.h>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <stdexcept>

#include "bench_internal.h"
#include "fluoro/renderer/compare.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/reference.h"
#include "fluoro/renderer/renderer.h"

namespace fluoro::bench {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

// mu_water 0.022 mm^-1 for every row: plastimatch's fixed value, so the peer is judged in the
// same units against the same truth.
const Attenuation kAtt = Attenuation::water_linear(0.022);

struct RowSpec {
  std::string name, setting;
  Method method = Method::raymarch;
  double step = 0;
  bool skip_empty = true, linear_mu = true;
  TextureFormat format = TextureFormat::snorm16;
  bool peer = false;
  double rays_per_voxel = 0;
  double refine_tolerance = 0;
};

const std::vector<RowSpec>& specs() {
  static const std::vector<RowSpec> s = {
      {"seed", "8-bit, paper", Method::seed},
      {"slices", "step 1", Method::slices, 1},
      {"slices-cpu", "step 1, native CPU", Method::cpu_slices, 1},
      {"raymarch-1", "step 1", Method::raymarch, 1},
      {"raymarch-0.5", "step 0.5 (default)", Method::raymarch, 0.5},
      {"raymarch-0.25", "step 0.25", Method::raymarch, 0.25},
      {"raymarch-1-noskip", "step 1, no empty-space skip", Method::raymarch, 1, false, true},
      {"raymarch-1-lut", "step 1, LUT fetch", Method::raymarch, 1, true, false},
      {"raymarch-1-half16", "step 1, half-float texture", Method::raymarch, 1, true, true,
       TextureFormat::half16},
      {"raymarch-1-float32", "step 1, float32 texture", Method::raymarch, 1, true, true,
       TextureFormat::float32},
      {"raymarch-1-rpv1", "step 1, 1 ray per voxel, resampled", Method::raymarch, 1, true, true,
       TextureFormat::snorm16, false, 1.0},
      {"slices-cpu-rpv1", "step 1, native CPU, 1 ray per voxel", Method::cpu_slices, 1, true, true,
       TextureFormat::snorm16, false, 1.0},
      {"slices-cpu-refine", "step 1, native CPU, every other ray, the rest where curved (3e-3)",
       Method::cpu_slices, 1, true, true, TextureFormat::snorm16, false, 0, 3e-3},
      {"slices-cpu-refine-1e-2",
       "step 1, native CPU, every other ray, the rest where curved (1e-2)", Method::cpu_slices, 1,
       true, true, TextureFormat::snorm16, false, 0, 1e-2},
      {"slices-cpu-motion", "step 2, 0.75 ray per voxel (adaptive quality's cheapest level)",
       Method::cpu_slices, 2, true, true, TextureFormat::snorm16, false, 0.75},
      {"siddon", "CPU double, exact voxels", Method::siddon},
      {"plastimatch", "peer: -i exact, CPU", Method::siddon, 0, true, true, TextureFormat::snorm16,
       true},
  };
  return s;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? kNaN : v[v.size() / 2];
}

double ms_since(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

struct Loaded {
  std::string name;
  std::shared_ptr<Volume> volume;
  std::optional<Phantom> phantom;
};

std::optional<Loaded> load(const std::string& spec, const Config& c) {
  const std::string& data_dir = c.data_dir;
  Loaded l;
  l.name = spec;
  if (spec.rfind("phantom-", 0) == 0) {
    std::string dims = spec.substr(8);
    int x = 0, y = 0, z = 0;
    if (std::sscanf(dims.c_str(), "%dx%dx%d", &x, &y, &z) != 3) {
      if (std::sscanf(dims.c_str(), "%d", &x) != 1)
        throw std::invalid_argument("bad phantom spec " + spec);
      y = z = x;
    }
    l.phantom = Phantom::thorax();
    l.volume = std::make_shared<Volume>(l.phantom->voxelize(Phantom::grid({x, y, z}, {0, 0, 0})));
    return l;
  }
  static const std::map<std::string, std::string> scans = {
      {"head", "head_ct_invesalius_0051"},
      {"chest", "chest_ct_lidc_idri_0001"},
      {"abdomen", "abdomen_ct_pancreatic_ct_cbct_seg_001"}};
  if (!c.read_volume) {
    std::printf("volume %s: skipped, this build reads no volume files (phantoms only)\n",
                spec.c_str());
    return std::nullopt;
  }
  std::string path = spec;
  if (auto it = scans.find(spec); it != scans.end()) {
    const fs::path dir = fs::path(data_dir) / "ct" / it->second;
    if (!fs::exists(dir)) {
      std::printf("volume %s: skipped, %s is absent (set FLUORO_DATA_DIR)\n", spec.c_str(),
                  dir.c_str());
      return std::nullopt;
    }
    path = dir.string();
    for (const auto& e : fs::directory_iterator(dir))
      if (e.path().extension() == ".mhd") path = e.path().string();
  }
  l.volume = std::make_shared<Volume>(c.read_volume(path));
  return l;
}

Detector detector(const std::string& spec) {
  int c = 0, r = 0;
  if (std::sscanf(spec.c_str(), "%dx%d", &c, &r) != 2) {
    if (std::sscanf(spec.c_str(), "%d", &c) != 1)
      throw std::invalid_argument("bad detector spec " + spec);
    r = c;
  }
  // 400 mm across the larger side, square pixels (1280x960 -> 400 x 300 mm).
  const double pitch = 400.0 / std::max(c, r);
  return Detector{pitch * c, pitch * r, c, r};
}

// Nominal work per frame, from the geometry alone: index-space path length inside the box,
// its extent along each axis (slice planes crossed) and the voxel boundaries crossed.
struct Work {
  double path = 0, axis[3] = {0, 0, 0}, crossings = 0;
};
Work work(const VolumeGrid& g, const Projection& p) {
  Work w;
  const glm::dvec3 s = g.lps_to_index(p.source);
  for (int j = 0; j < p.detector.rows; ++j)
    for (int i = 0; i < p.detector.cols; ++i) {
      const glm::dvec3 dl = g.lps_to_index(p.pixel_centre(i, j)) - s;
      double t0 = 0, t1 = 1;
      for (int a = 0; a < 3; ++a) {
        if (dl[a] == 0) {
          if (s[a] < -0.5 || s[a] > g.dims[a] - 0.5) t1 = -1;
          continue;
        }
        double ta = (-0.5 - s[a]) / dl[a], tb = (g.dims[a] - 0.5 - s[a]) / dl[a];
        if (ta > tb) std::swap(ta, tb);
        t0 = std::max(t0, ta);
        t1 = std::min(t1, tb);
      }
      if (t1 <= t0) continue;
      const glm::dvec3 d = (t1 - t0) * glm::abs(dl);
      w.path += glm::length(d);
      for (int a = 0; a < 3; ++a) w.axis[a] += d[a];
      w.crossings += d.x + d.y + d.z;
    }
  return w;
}

// plastimatch 1.9.4 ignores direction cosines, so the peer gets the same voxels re-indexed to
// an identity direction where the header's direction is diagonal with flips (the head CT's
// j axis runs anterior). Returns nullopt for other orientations.
std::optional<Volume> with_identity_direction(const Volume& v) {
  const glm::dmat3& d = v.grid.direction;
  bool flip[3];
  for (int a = 0; a < 3; ++a) {
    for (int r = 0; r < 3; ++r)
      if (r != a && std::abs(d[a][r]) > 1e-9) return std::nullopt;
    if (std::abs(std::abs(d[a][a]) - 1.0) > 1e-9) return std::nullopt;
    flip[a] = d[a][a] < 0;
  }
  Volume out = v;
  const glm::ivec3 n = v.grid.dims;
  glm::dvec3 last_corner(0.0);
  for (int a = 0; a < 3; ++a) last_corner[a] = flip[a] ? n[a] - 1 : 0;
  out.grid.origin = v.grid.index_to_lps(last_corner);
  out.grid.direction = glm::dmat3(1.0);
  for (int k = 0; k < n.z; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i)
        out.hu[(std::size_t(k) * n.y + j) * n.x + i] =
            v.at(flip[0] ? n.x - 1 - i : i, flip[1] ? n.y - 1 - j : j, flip[2] ? n.z - 1 - k : k);
  return out;
}

}  // namespace

std::string machine_cpu() {
  std::ifstream f("/proc/cpuinfo");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
  return "unknown CPU";
}

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : s + ",") {
    if (c == ',') {
      if (!cur.empty()) out.push_back(cur);
      cur.clear();
    } else {
      cur += c;
    }
  }
  return out;
}

std::vector<std::string> rows() {
  std::vector<std::string> n;
  for (const auto& s : specs()) n.push_back(s.name);
  return n;
}

Config quick_config(const std::string& data_dir) {
  Config c;
  c.quick = true;
  c.data_dir = data_dir;
  c.volumes = {"phantom-128x128x53", "head"};
  c.detectors = {"128"};
  c.repeats = 3;
  return c;
}

Config full_config(const std::string& data_dir) {
  Config c;
  c.data_dir = data_dir;
  c.volumes = {"phantom-256x256x106", "phantom-256", "phantom-512", "head", "chest"};
  c.detectors = {"256", "512", "1280x960"};
  return c;
}

int run(const Config& c) {
  for (const auto& m : c.methods)
    if (std::find_if(specs().begin(), specs().end(),
                     [&](const RowSpec& s) { return s.name == m; }) == specs().end())
      throw std::invalid_argument("unknown bench row '" + m + "'");
  auto wanted = [&](const RowSpec& s) {
    return c.methods.empty() ||
           std::find(c.methods.begin(), c.methods.end(), s.name) != c.methods.end();
  };
  Renderer renderer;
  Machine machine;
  machine.cpu = machine_cpu();
  machine.cores = int(sysconf(_SC_NPROCESSORS_ONLN));
  machine.gl_renderer = renderer.gl_renderer();
  char date[32];
  const std::time_t now = std::time(nullptr);
  std::strftime(date, sizeof date, "%Y-%m-%d", std::gmtime(&now));
  machine.date = date;
  std::printf("fluoro bench: %s, %d cores; GL_RENDERER %s (%s)\n", machine.cpu.c_str(),
              machine.cores, machine.gl_renderer.c_str(), renderer.egl_platform().c_str());
  const fs::path work_dir =
      fs::temp_directory_path() / ("fluoro_bench_" + std::to_string(::getpid()));
  fs::create_directories(work_dir);

  std::vector<Row> out;
  for (const auto& vspec : c.volumes) {
    const auto loaded = load(vspec, c);
    if (!loaded) continue;
    const Volume& vol = *loaded->volume;
    const auto& dims = vol.grid.dims;
    std::printf("volume %s: %dx%dx%d, %.3gx%.3gx%.3g mm\n", vspec.c_str(), dims.x, dims.y, dims.z,
                vol.grid.spacing.x, vol.grid.spacing.y, vol.grid.spacing.z);
    // Upload once per texture format a wanted row uses; time it.
    std::map<TextureFormat, std::pair<int, double>> uploaded;
    for (const auto& s : specs()) {
      if (!wanted(s) || uploaded.count(s.format)) continue;
      const auto t = Clock::now();
      const int id = renderer.add_volume(loaded->volume, s.format);
      uploaded[s.format] = {id, ms_since(t)};
    }
    std::string peer_file;
    for (const auto& dspec : c.detectors) {
      const Detector det = detector(dspec);
      CArmPose pose;
      pose.primary_deg = c.primary_deg;
      pose.secondary_deg = c.secondary_deg;
      const glm::dvec3 iso = vol.grid.box_centre_lps();
      const Projection proj = Projection::from(pose, det, iso);
      auto t = Clock::now();
      const Image ref = render_trilinear_reference(vol, proj, kAtt);
      std::printf("  detector %s: trilinear reference %.0f ms\n", dspec.c_str(), ms_since(t));
      const Image sid = render_siddon(vol, proj, kAtt);
      std::optional<Image> analytic;
      if (loaded->phantom) analytic = render_analytic(*loaded->phantom, proj, kAtt.mu_water());
      const Work w = work(vol.grid, proj);
      const std::size_t first_row = out.size();
      for (const auto& s : specs()) {
        if (!wanted(s)) continue;
        Row r;
        r.volume = vspec;
        r.detector = dspec;
        r.method = s.name;
        r.setting = s.setting;
        r.host_mb = vol.hu.size() * 2.0 / 1048576.0;
        Image img;
        std::vector<double> ms;
        double samples = 0;
        if (s.peer) {
          PeerRun pr;
          if (peer_file.empty() && c.write_volume) {
            if (const auto same = with_identity_direction(vol)) {
              peer_file = (work_dir / "volume.mha").string();
              c.write_volume(*same, peer_file);
            }
          }
          if (!c.write_volume)
            pr.error = "this build writes no volume files for the peer";
          else if (peer_file.empty())
            pr.error = "volume orientation is not diagonal; plastimatch ignores direction cosines";
          else
            pr = run_plastimatch(peer_file, proj, iso, c.repeats, work_dir.string());
          if (!pr.error.empty()) {
            r.note = pr.error;
            std::printf("    %-20s skipped: %s\n", s.name.c_str(), pr.error.c_str());
            out.push_back(r);
            continue;
          }
          img = pr.image;
          ms = pr.ms;
          samples = w.crossings;
        } else {
          const auto [id, upload_ms] = uploaded.at(s.format);
          RenderSettings rs;
          rs.method = s.method;
          rs.step = s.step;
          rs.attenuation = kAtt;
          rs.skip_empty = s.skip_empty;
          rs.linear_mu = s.linear_mu;
          rs.rays_per_voxel = s.rays_per_voxel;
          rs.refine_tolerance = s.refine_tolerance;
          rs.reuse_unchanged = false;  // every frame is a fresh render
          const int reps = s.method == Method::siddon ? std::max(1, c.repeats / 2) : c.repeats;
          RenderResult res = renderer.render(id, proj, rs);  // warm-up
          for (int k = 0; k < reps; ++k) {
            res = renderer.render(id, proj, rs);
            ms.push_back(res.render_ms);
          }
          img = res.line_integral;
          if (s.method != Method::siddon) {
            r.gpu_mb = renderer.gpu_bytes(id) / 1048576.0;
            r.upload_ms = upload_ms;
          }
          const double ray_share =
              double(res.ray_cols) * res.ray_rows / (double(det.cols) * det.rows);
          if (s.method == Method::raymarch)
            samples = ray_share * w.path / res.step;
          else if (s.method == Method::siddon)
            samples = w.crossings;
          else
            samples = ray_share * w.axis[res.slice_axis] / res.step;
        }
        r.ms_median = median(ms);
        r.ms_min = *std::min_element(ms.begin(), ms.end());
        r.msamples_per_s = samples / (r.ms_median * 1e3);
        const ErrorStats e = compare(img, ref);
        r.err_mean = e.mean_rel;
        r.err_p99 = e.p99_rel;
        r.err_max = e.max_rel;
        r.err_siddon = compare(img, sid).mean_rel;
        if (analytic) r.err_analytic = compare(img, *analytic).mean_rel;
        if (!e.finite) r.note = "non-finite output";
        std::printf("    %-20s %9.2f ms  err %.2e\n", s.name.c_str(), r.ms_median, r.err_mean);
        std::fflush(stdout);
        out.push_back(r);
      }
      // Speed-up over the peer at equal or lower error.
      const auto peer = std::find_if(out.begin() + first_row, out.end(),
                                     [](const Row& r) { return r.method == "plastimatch"; });
      if (peer != out.end() && std::isfinite(peer->ms_median))
        for (auto it = out.begin() + first_row; it != out.end(); ++it)
          if (it->method != "plastimatch" && std::isfinite(it->ms_median) &&
              it->err_mean <= peer->err_mean)
            it->peer_speedup = peer->ms_median / it->ms_median;
    }
    for (const auto& [f, u] : uploaded) renderer.remove_volume(u.first);
  }
  fs::remove_all(work_dir);

  print_table(out, machine);
  if (!c.csv.empty()) write_csv(c.csv, out);
  if (!c.json.empty()) write_json(c.json, out, machine);
  int rc = 0;
  if (!c.plot.empty()) {
    const std::string err = write_plot(c.plot, out);
    if (!err.empty()) {
      std::printf("plot not written: %s\n", err.c_str());
      if (c.quick) rc = 1;
    }
  }
  if (!c.update_doc.empty()) update_doc(c.update_doc, out, machine, c.plot);

  if (c.quick) {
    // Sanity, not speed: every row filled, errors within the bounds the tests pin.
    for (const Row& r : out) {
      // Coarser rows have looser bounds: resampled (rpv), refined (interpolated where smooth)
      // and motion levels trade error for time.
      const bool coarse = r.method.find("rpv") != std::string::npos ||
                          r.method.find("refine") != std::string::npos ||
                          r.method.find("motion") != std::string::npos;
      const double bound = r.method == "seed"          ? 0.8
                           : r.method == "siddon"      ? 5e-2
                           : r.method == "plastimatch" ? 0.2
                           : coarse                    ? 5e-2
                                                       : 2e-3;
      const bool filled = std::isfinite(r.ms_median) && r.ms_median > 0 &&
                          std::isfinite(r.err_mean) && std::isfinite(r.msamples_per_s) &&
                          r.note.empty();
      if (!filled || !(r.err_mean < bound)) {
        std::printf("QUICK CHECK FAILED: %s %s %s: ms %.3g err %.3g (bound %.1e) %s\n",
                    r.volume.c_str(), r.detector.c_str(), r.method.c_str(), r.ms_median, r.err_mean,
                    bound, r.note.c_str());
        rc = 1;
      }
    }
    std::printf("quick check: %zu rows, %s\n", out.size(),
                rc ? "FAILED" : "all filled and within bounds");
  }
  return rc;
}

}  // namespace fluoro::bench
