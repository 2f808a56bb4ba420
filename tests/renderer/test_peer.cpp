// A peer as oracle: siddon against plastimatch's exact mode (Debian plastimatch) on the same
// volume file and geometry. plastimatch writes 0.1 x the line integral with
// mu = 0.022 (1 + HU/1000) above -800 HU (0 below), and its columns run the other way
// (../shared/DESIGN.md); the volume here has no HU between -1000 and -800, so both
// attenuation laws agree exactly.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/reference.h"
#include "fluoro/renderer/volume_io.h"
#include "support/renderer.h"

namespace fluoro {
namespace {

namespace fs = std::filesystem;

// Reads a single-channel little-endian PFM into rows in file order.
Image read_pfm(const fs::path& path) {
  std::ifstream f(path, std::ios::binary);
  std::string magic;
  int w = 0, h = 0;
  double scale = 0;
  f >> magic >> w >> h >> scale;
  f.get();
  if (magic != "Pf" || w <= 0 || h <= 0 || scale >= 0)
    throw std::runtime_error(path.string() + ": not a little-endian grey PFM");
  std::vector<float> px(std::size_t(w) * h);
  f.read(reinterpret_cast<char*>(px.data()), std::streamsize(px.size() * 4));
  if (!f) throw std::runtime_error(path.string() + ": truncated PFM");
  Image img(w, h);
  std::copy(px.begin(), px.end(), img.px.begin());
  return img;
}

TEST(Peer, SiddonAgreesWithPlastimatchExact) {
  if (std::system("plastimatch --version > /dev/null 2>&1") != 0)
    FAIL() << "plastimatch is not installed: run scripts/install-deps.sh --test (Debian package "
              "plastimatch)";
  const fs::path dir = fs::temp_directory_path() / ("fluoro_peer_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  Volume v = Phantom::thorax().voxelize(Phantom::grid({96, 96, 88}, {0, 0, 0}));
  for (auto& h : v.hu)
    if (h < -800) h = -1000;  // plastimatch's threshold: nothing between air and -800 HU
  write_volume(v, (dir / "ct.mha").string());
  const Attenuation att = Attenuation::water_linear(0.022);
  const int n = 64;
  struct Pose {
    double a, b;
  };
  for (Pose pose : {Pose{0, 0}, Pose{30, 20}, Pose{-60, -15}}) {
    const Projection p =
        test::projection(pose.a, pose.b, n, v.grid.box_centre_lps(), 1100, 750, 300);
    const glm::dvec3 iso = v.grid.box_centre_lps();
    char cmd[1024];
    std::snprintf(
        cmd, sizeof cmd,
        "plastimatch drr -A cpu -i exact -t pfm -r \"%d %d\" -z \"300 300\" --sad 750 --sid 1100 "
        "-o \"%.9g %.9g %.9g\" -a 1 --nrm \"%.12g %.12g %.12g\" -O %s/pm %s/ct.mha > %s/log.txt "
        "2>&1",
        n, n, iso.x, iso.y, iso.z, -p.d.x, -p.d.y, -p.d.z, dir.c_str(), dir.c_str(), dir.c_str());
    ASSERT_EQ(std::system(cmd), 0) << cmd;
    const Image pm = read_pfm(dir / "pm0000.pfm");
    ASSERT_EQ(pm.cols, n);
    Image mapped(n, n);
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) mapped.at(i, j) = 10.0 * pm.at(n - 1 - i, j);  // columns reversed
    const ErrorStats e = compare(mapped, render_siddon(v, p, att));
    test::print("plastimatch vs siddon, pose " + std::to_string(int(pose.a)) + "," +
                    std::to_string(int(pose.b)),
                e);
    EXPECT_GT(e.rays, n * n / 2);
    EXPECT_LT(e.rel_rms, 1e-6);  // measured 4e-8: float32 rounding of plastimatch's output
    EXPECT_LT(e.max_rel, 1e-5);
  }
  fs::remove_all(dir);
}

}  // namespace
}  // namespace fluoro
