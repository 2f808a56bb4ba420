#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "bench_internal.h"

namespace fluoro::bench {
namespace {

namespace fs = std::filesystem;

bool read_pfm(const fs::path& path, Image& out) {
  std::ifstream f(path, std::ios::binary);
  std::string magic;
  int w = 0, h = 0;
  double scale = 0;
  f >> magic >> w >> h >> scale;
  f.get();
  if (magic != "Pf" || w <= 0 || h <= 0 || scale >= 0) return false;
  std::vector<float> px(std::size_t(w) * h);
  f.read(reinterpret_cast<char*>(px.data()), std::streamsize(px.size() * 4));
  if (!f) return false;
  out = Image(w, h);
  // plastimatch writes 0.1 x the line integral, columns mirrored (../shared/DESIGN.md).
  for (int j = 0; j < h; ++j)
    for (int i = 0; i < w; ++i) out.at(i, j) = 10.0 * px[std::size_t(j) * w + (w - 1 - i)];
  return true;
}

}  // namespace

PeerRun run_plastimatch(const std::string& volume_file, const Projection& p, glm::dvec3 iso,
                        int runs, const std::string& workdir) {
  PeerRun r;
  if (std::system("plastimatch --version > /dev/null 2>&1") != 0) {
    r.error = "plastimatch not installed (Debian package plastimatch)";
    return r;
  }
  const Detector& d = p.detector;
  if (d.cols != d.rows || d.width_mm != d.height_mm) {
    // Square detectors agree with siddon to 4e-8 (tests/renderer/test_peer.cpp); for non-square
    // ones no reading of -r/-z and of the PFM layout reproduced our image (best: 7 % apart).
    r.error = "non-square detector: plastimatch's row/column geometry not matched";
    return r;
  }
  const std::string log = workdir + "/plastimatch.log";
  char cmd[2048];
  // -r is "ROWS COLS", -z "HEIGHT WIDTH" in mm; --nrm is the unit vector isocentre -> source.
  std::snprintf(
      cmd, sizeof cmd,
      "plastimatch drr -A cpu -i exact -t pfm -r \"%d %d\" -z \"%.9g %.9g\" --sad %.9g "
      "--sid %.9g -o \"%.9g %.9g %.9g\" -a 1 --nrm \"%.12g %.12g %.12g\" -O %s/pm %s > %s 2>&1",
      d.rows, d.cols, d.height_mm, d.width_mm, glm::length(iso - p.source), p.sid_mm, iso.x, iso.y,
      iso.z, -p.d.x, -p.d.y, -p.d.z, workdir.c_str(), volume_file.c_str(), log.c_str());
  for (int k = 0; k < runs; ++k) {
    if (std::system(cmd) != 0) {
      r.error = "plastimatch failed; see " + log;
      return r;
    }
    std::ifstream in(log);
    std::string line;
    double total = kNaN;
    while (std::getline(in, line))
      if (line.rfind("Total time:", 0) == 0) total = std::atof(line.c_str() + 11) * 1000.0;
    if (!std::isfinite(total)) {
      r.error = "plastimatch printed no 'Total time'; see " + log;
      return r;
    }
    r.ms.push_back(total);
  }
  if (!read_pfm(workdir + "/pm0000.pfm", r.image) || r.image.cols != d.cols ||
      r.image.rows != d.rows)
    r.error = "cannot read plastimatch's image " + workdir + "/pm0000.pfm";
  return r;
}

}  // namespace fluoro::bench
