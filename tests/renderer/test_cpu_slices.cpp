// The slices-cpu kernels against each other without a GL context (renderer/src/cpu_slices.h):
// eight rays of a row at a time (AVX-512) must give the frame that one ray at a time gives, at
// every pose, detector density, plane step and cast mask, including the planes that leave the
// tile's fast path (rays spread over more than two voxel rows or 30 voxels), the rays through
// the volume's last voxels, and rays that start inside the box.
#include <gtest/gtest.h>

#include <cstdio>
#include <random>

#include "cpu_slices.h"
#include "fluoro/renderer/compare.h"
#include "fluoro/renderer/phantom.h"

namespace fluoro::detail {
namespace {

const Attenuation kWater = Attenuation::water_linear(0.0206);

Projection view(double primary, double secondary, glm::ivec2 pixels, glm::dvec3 iso,
                double sod = 750, double det_mm = 300) {
  CArmPose pose;
  pose.primary_deg = primary;
  pose.secondary_deg = secondary;
  pose.sid_mm = 1100;
  pose.sod_mm = sod;
  return Projection::from(pose, Detector{det_mm, det_mm, pixels.x, pixels.y}, iso);
}

// Pseudo-random HU over the whole int16 range of CT, air below -1000 and metal included.
Volume random_volume(glm::ivec3 dims, glm::dvec3 spacing, unsigned seed) {
  Volume v;
  v.name = "random";
  v.grid.dims = dims;
  v.grid.spacing = spacing;
  v.grid.origin = -0.5 * glm::dvec3(dims - 1) * spacing;
  v.hu.resize(v.grid.voxel_count());
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> hu(-1100, 3000), metal(0, 40);
  for (auto& h : v.hu) h = std::int16_t(metal(rng) == 0 ? 30000 : hu(rng));
  return v;
}

// noisy: a volume of random voxels with metal, where every sample is an edge.
void expect_same(const Volume& v, const Projection& p, double step,
                 const std::vector<std::uint8_t>* cast, const std::string& what, bool noisy) {
  const SliceStack st = slice_stack(v.grid, p, step);
  const Image tiles = render_cpu_slices(v, p, kWater, st, nullptr, cast, CpuSlicesKernel::best);
  const Image rays = render_cpu_slices(v, p, kWater, st, nullptr, cast, CpuSlicesKernel::per_ray);
  const ErrorStats e = compare(tiles, rays);
  std::printf("  %-44s axis %d  mean %.2e  max %.2e  max abs %.2e  rays %ld\n", what.c_str(),
              st.axis, e.mean_rel, e.max_rel, e.max_abs, e.rays);
  ASSERT_TRUE(e.finite) << what;
  EXPECT_GT(e.rays, 0) << what;
  // The fixed-point weights along x move a sample by at most 2^-15 voxel: measured up to
  // 1.1e-6 / 1.2e-4 / 2.2e-5 (mean / max / max abs) on the phantom (the max on rays grazing
  // the box), 6.4e-6 / 1.7e-4 / 1.2e-4 on the random voxels. A wrong neighbour costs 1e-2.
  EXPECT_LT(e.mean_rel, noisy ? 2e-5 : 3e-6) << what;
  EXPECT_LT(e.max_rel, noisy ? 5e-4 : 3e-4) << what;
  EXPECT_LT(e.max_abs, noisy ? 5e-4 : 1e-4) << what;
  for (std::size_t k = 0; k < tiles.px.size(); ++k)
    if (cast && !(*cast)[k]) {
      ASSERT_EQ(tiles.px[k], 0.0) << what << ", pixel " << k;
    }
}

TEST(CpuSlicesKernels, EightRaysAtATimeEqualOneRayAtATime) {
  if (!cpu_slices_tiles_available())
    GTEST_SKIP() << "this CPU lacks AVX-512 BW/VL: slices-cpu runs one ray at a time only";
  const Phantom ph = Phantom::thorax();
  const Volume thorax = ph.voxelize(Phantom::grid({96, 96, 88}, glm::dvec3(0)));
  const Volume noise = random_volume({41, 36, 30}, {1.1, 0.9, 2.5}, 11);
  struct Pose {
    double primary, secondary;
  };
  // AP and oblique (planes across y, x in-plane as C), steep cranial (planes across z, x as
  // B), lateral and steep oblique (planes across x: the gathers of both slices at once).
  const Pose poses[] = {{0, 0}, {30, 20}, {-30, -35}, {20, 80}, {90, 0}};
  for (const Volume* v : {&thorax, &noise}) {
    const glm::dvec3 iso = v->grid.box_centre_lps();
    for (const Pose& q : poses)
      // Dense rays (many per voxel), about one per voxel, sparse (the 30-voxel spread and
      // the gathers), an odd size that leaves a short last tile in every row, and a detector
      // wider than the box (rays through the volume's last voxels).
      for (const auto& [px, det_mm] :
           {std::pair{glm::ivec2(160, 160), 300.0}, std::pair{glm::ivec2(64, 64), 300.0},
            std::pair{glm::ivec2(12, 12), 300.0}, std::pair{glm::ivec2(37, 53), 300.0},
            std::pair{glm::ivec2(64, 64), 700.0}})
        for (double step : {1.0, 0.5, 2.0}) {
          char what[96];
          std::snprintf(what, sizeof what, "%s %+.0f/%+.0f %dx%d over %.0f mm, step %.1f",
                        v->name.c_str(), q.primary, q.secondary, px.x, px.y, det_mm, step);
          expect_same(*v, view(q.primary, q.secondary, px, iso, 750, det_mm), step, nullptr, what,
                      v == &noise);
        }
    // The source inside the box: every ray starts on a partial slab at its own plane.
    expect_same(*v, view(20, 10, {48, 48}, iso, 30, 200), 1.0, nullptr, v->name + " source inside",
                v == &noise);
    // A cast mask (as the refined render's passes give): tiles of scattered rays.
    const Projection p = view(30, 20, {96, 96}, iso);
    std::vector<std::uint8_t> cast(std::size_t(96) * 96);
    std::mt19937 rng(5);
    for (auto& c : cast) c = std::uint8_t(rng() % 3 == 0);
    expect_same(*v, p, 1.0, &cast, v->name + " a third of the rays", v == &noise);
  }
}

}  // namespace
}  // namespace fluoro::detail
