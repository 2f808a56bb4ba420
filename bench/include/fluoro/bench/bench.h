// The speed-against-error benchmark (`fluoro bench`): every method and quality setting, on the
// same volumes and detectors, timed the same way and judged against one common truth (the
// double-precision trilinear integral), with plastimatch as a peer in the same run.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "fluoro/renderer/volume.h"

namespace fluoro::bench {

struct Config {
  // Volume specs: "phantom-NxNxN" (or "phantom-N"), "head", "chest", "abdomen" (the scans in
  // <data_dir>/ct), or a path to a volume file or DICOM folder.
  std::vector<std::string> volumes;
  std::vector<std::string> detectors;  // "N" (square) or "COLSxROWS"
  std::vector<std::string> methods;    // row names to keep (see rows()); empty: all
  int repeats = 5;                     // timed frames after one warm-up frame
  double primary_deg = 0, secondary_deg = 0;
  std::string data_dir;                     // holds ct/
  std::string json, csv, plot, update_doc;  // outputs; empty: not written
  bool quick = false;                       // sanity bounds are checked (exit code 1 when broken)
  // File I/O, passed in so that a build without ITK (bench/gpu.sh's fluoro-gpubench) can run
  // the phantom rows: without read_volume only phantom-* volumes run, without write_volume
  // the peer is skipped (it reads the volume from a file).
  std::function<Volume(const std::string&)> read_volume;
  std::function<void(const Volume&, const std::string&)> write_volume;
};

// The quick configuration CI runs: a small phantom and the head CT at 128x128.
Config quick_config(const std::string& data_dir);
// The configuration behind docs/BENCHMARKS.md.
Config full_config(const std::string& data_dir);

// "a,b,,c" -> {"a", "b", "c"}: the list options of the command lines.
std::vector<std::string> split_list(const std::string& s);

// The names of the rows (method + quality setting) the benchmark knows.
std::vector<std::string> rows();

// Runs the sweep, prints the table, writes the outputs. Returns a process exit code.
int run(const Config& c);

// `fluoro bench-effects`: the per-frame cost of each contrast-and-realism effect, on and off,
// on the phantom (docs/BENCHMARKS.md, "Effects"), and optionally the pictures docs/ shows.
struct EffectsConfig {
  glm::ivec3 phantom_dims{256, 256, 236};
  int size = 512;          // detector pixels per side
  int frames = 9;          // timed frames per row, after a warm-up
  std::string images;      // folder for contrast-filled.png, dsa.png, low-dose.png; empty: none
  std::string update_doc;  // the Markdown file whose "effects" section is replaced; empty: none
  std::string only;        // one effect's rows (the table's first column, "devices"); empty: all
  // With images: the devices over this chest CT too (a DICOM folder; absent: said, skipped).
  std::string chest_ct;
  std::function<Volume(const std::string&)> read_volume;
};
int run_effects(const EffectsConfig& c);

}  // namespace fluoro::bench
