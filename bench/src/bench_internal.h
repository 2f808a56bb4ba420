// Private to the benchmark: one measured row, the peer runner and the report writers.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "fluoro/bench/bench.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/image.h"
#include "fluoro/renderer/volume.h"

namespace fluoro::bench {

constexpr double kNaN = NAN;

struct Row {
  std::string volume, detector, method, setting;
  double ms_median = kNaN, ms_min = kNaN;
  double msamples_per_s = kNaN;  // nominal samples (or voxel crossings) per second
  double err_mean = kNaN, err_p99 = kNaN, err_max = kNaN;  // vs the trilinear reference
  double err_siddon = kNaN;    // mean relative difference from the siddon image
  double err_analytic = kNaN;  // mean relative error vs the analytic phantom
  double gpu_mb = kNaN, upload_ms = kNaN, host_mb = kNaN;
  double peer_speedup = kNaN;  // plastimatch ms / this ms, at equal or lower error
  std::string note;
};

struct Machine {
  std::string cpu, gl_renderer, date;
  int cores = 0;
};

// plastimatch's exact mode on `volume_file`, same geometry: its image (x10, columns reversed
// into this project's convention) and its own reported render times ("Total time").
struct PeerRun {
  Image image;
  std::vector<double> ms;
  std::string error;  // non-empty when plastimatch is missing or failed
};
PeerRun run_plastimatch(const std::string& volume_file, const Projection& p, glm::dvec3 iso,
                        int runs, const std::string& workdir);

std::string machine_cpu();  // /proc/cpuinfo's model name

void print_table(const std::vector<Row>& rows, const Machine& m);
// Replaces the text between "<!-- tag:begin" and "<!-- tag:end -->" in the file at path (the
// markers included; `text` carries its own) or appends it when the markers are absent.
void replace_section(const std::string& path, const std::string& tag, const std::string& text);
void write_csv(const std::string& path, const std::vector<Row>& rows);
void write_json(const std::string& path, const std::vector<Row>& rows, const Machine& m);
// gnuplot (Debian gnuplot-nox); returns an error message, empty on success.
std::string write_plot(const std::string& path, const std::vector<Row>& rows);
void update_doc(const std::string& path, const std::vector<Row>& rows, const Machine& m,
                const std::string& plot_path);

}  // namespace fluoro::bench
