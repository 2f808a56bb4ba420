// Every render method against the references, on llvmpipe in CI (real GL, no stand-in).
// Bounds come from measurement and are recorded in docs/PHYSICS.md.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "fluoro/renderer/image_io.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/reference.h"
#include "support/renderer.h"

namespace fluoro {
namespace {

const Attenuation kAtt = Attenuation::water_linear(0.0206);

RenderResult gpu(int id, const Projection& p, Method m, double step = 0) {
  RenderSettings s;
  s.method = m;
  s.step = step;
  s.attenuation = kAtt;
  return test::renderer().render(id, p, s);
}

using test::PhantomScene;

// Two poses: AP and an oblique LAO 30 / CRA 20, a 400 mm detector that takes in the body.
std::vector<Projection> poses(const Volume& v, int pixels) {
  return {test::projection(0, 0, pixels, v.grid.box_centre_lps(), 1100, 750, 400),
          test::projection(30, 20, pixels, v.grid.box_centre_lps(), 1100, 750, 400)};
}

TEST(Accuracy, PhantomAgainstAnalytic) {
  // The voxelised phantom (2.8 mm voxels) against its closed-form integrals: what remains is
  // the voxelisation (partial volume at rib and vessel edges), the same for every exact method.
  PhantomScene s({128, 128, 118});
  for (const Projection& p : poses(*s.v, 96)) {
    const Image truth = render_analytic(s.ph, p, kAtt.mu_water());
    const ErrorStats sid = test::measure("siddon vs analytic", render_siddon(*s.v, p, kAtt), truth);
    const ErrorStats tri = test::measure("trilinear-ref vs analytic",
                                         render_trilinear_reference(*s.v, p, kAtt), truth);
    const ErrorStats ray =
        test::measure("raymarch vs analytic", gpu(s.id, p, Method::raymarch).line_integral, truth);
    const ErrorStats sli =
        test::measure("slices vs analytic", gpu(s.id, p, Method::slices).line_integral, truth);
    const ErrorStats seed =
        test::measure("seed vs analytic", gpu(s.id, p, Method::seed).line_integral, truth);
    for (const ErrorStats* e : {&sid, &tri, &ray, &sli}) {
      EXPECT_GT(e->rays, 8000);
      EXPECT_LT(e->mean_rel, 1e-2);
      EXPECT_LT(e->p99_rel, 6e-2);
      EXPECT_LT(e->max_rel, 0.15);
    }
    EXPECT_GT(seed.mean_rel, 0.03);  // the paper's 8-bit method: large, pinned, not absent
    EXPECT_LT(seed.mean_rel, 0.4);
  }
}

TEST(Accuracy, GpuAgainstTrilinearReference) {
  PhantomScene s({128, 128, 118});
  for (const Projection& p : poses(*s.v, 96)) {
    const Image ref = render_trilinear_reference(*s.v, p, kAtt);
    const ErrorStats r1 =
        test::measure("raymarch step 1", gpu(s.id, p, Method::raymarch, 1.0).line_integral, ref);
    const ErrorStats r05 = test::measure("raymarch step 0.5 (default)",
                                         gpu(s.id, p, Method::raymarch).line_integral, ref);
    const ErrorStats r025 = test::measure("raymarch step 0.25",
                                          gpu(s.id, p, Method::raymarch, 0.25).line_integral, ref);
    const ErrorStats s1 =
        test::measure("slices step 1 (default)", gpu(s.id, p, Method::slices).line_integral, ref);
    const ErrorStats s025 =
        test::measure("slices step 0.25", gpu(s.id, p, Method::slices, 0.25).line_integral, ref);
    EXPECT_LT(r05.mean_rel, 3e-4);
    EXPECT_LT(r05.p99_rel, 2e-3);
    EXPECT_LT(r05.max_rel, 2e-2);
    EXPECT_LT(r025.mean_rel, 1e-4);
    EXPECT_LT(r025.mean_rel, r1.mean_rel / 3);  // second-order convergence in the step
    EXPECT_LT(s1.mean_rel, 2e-3);
    EXPECT_LT(s1.p99_rel, 2e-2);
    EXPECT_LT(s025.mean_rel, 2e-4);
    const ErrorStats seed =
        test::measure("seed vs slices", gpu(s.id, p, Method::seed).line_integral,
                      gpu(s.id, p, Method::slices).line_integral);
    EXPECT_GT(seed.mean_rel, 0.03);  // measured 0.07 (AP) and 0.21 (LAO 30 / CRA 20)
    EXPECT_LT(seed.mean_rel, 0.4);
  }
}

// RenderSettings::refine_tolerance: a quarter of the rays first, the rest where the image
// curves. Against the trilinear truth it stays within 1e-3 of the full-resolution frame's mean
// error on the phantom with fewer rays, and on a volume of random 4 mm voxels (curved
// everywhere) it casts nearly every ray and matches the full frame.
TEST(Accuracy, RefinedCpuSlicesCastFewerRaysWithinTheirTolerance) {
  PhantomScene s({128, 128, 118});
  Renderer& r = test::renderer();
  auto settings = [](double tolerance) {
    RenderSettings x;
    x.method = Method::cpu_slices;
    x.attenuation = kAtt;
    x.reuse_unchanged = false;
    x.refine_tolerance = tolerance;
    return x;
  };
  for (const Projection& p : poses(*s.v, 160)) {
    const Image ref = render_trilinear_reference(*s.v, p, kAtt);
    const ErrorStats whole =
        test::measure("slices-cpu", r.render(s.id, p, settings(0)).line_integral, ref);
    const RenderResult got = r.render(s.id, p, settings(3e-3));
    const ErrorStats e = test::measure("slices-cpu refined (3e-3)", got.line_integral, ref);
    const RenderResult loose = r.render(s.id, p, settings(1e-2));
    std::printf("  rays cast: %.1f %% of the pixels (%.1f %% at 1e-2)\n", 100 * got.cast_share,
                100 * loose.cast_share);
    EXPECT_GE(got.cast_share, 0.25);
    EXPECT_LT(got.cast_share, 0.9);
    EXPECT_LT(loose.cast_share, got.cast_share);
    EXPECT_LT(e.mean_rel, whole.mean_rel + 1e-3);
  }
  const auto voxels = test::random_volume({16, 16, 16}, {4, 4, 4}, -1000, 1500, 7);
  const int id = r.add_volume(voxels);
  const Projection p = test::projection(15, 10, 96, voxels->grid.box_centre_lps(), 1100, 750, 120);
  const Image whole = r.render(id, p, settings(0)).line_integral;
  const RenderResult got = r.render(id, p, settings(3e-3));
  const ErrorStats e =
      test::measure("random voxels, refined against whole", got.line_integral, whole);
  std::printf("  rays cast: %.1f %% of the pixels\n", 100 * got.cast_share);
  EXPECT_GT(got.cast_share, 0.9);
  EXPECT_LT(e.mean_rel, 1e-3);
  r.remove_volume(id);
  // Narrow detectors (a line, three pixels) are cast whole: every pixel filled, as without.
  for (const auto [c, rr] :
       {std::pair{1, 9}, std::pair{9, 1}, std::pair{3, 12}, std::pair{12, 4}}) {
    CArmPose pose;
    pose.primary_deg = 30;
    pose.secondary_deg = 20;
    const Projection q =
        Projection::from(pose, Detector{20.0 * c, 20.0 * rr, c, rr}, s.v->grid.box_centre_lps());
    const Image want = r.render(s.id, q, settings(0)).line_integral;
    const RenderResult narrow = r.render(s.id, q, settings(3e-3));
    EXPECT_EQ(narrow.line_integral.px, want.px) << c << "x" << rr;
    EXPECT_EQ(narrow.cast_share, 1.0);
  }
  // Only slices-cpu refines, and only within (0, 0.1].
  for (auto [m, tol] : {std::pair{Method::raymarch, 1e-3}, std::pair{Method::cpu_slices, -1.0},
                        std::pair{Method::cpu_slices, 0.5}}) {
    RenderSettings bad = settings(tol);
    bad.method = m;
    try {
      r.render(s.id, poses(*s.v, 16)[0], bad);
      ADD_FAILURE() << "accepted " << tol;
    } catch (const InvalidSetting& x) {
      EXPECT_EQ(x.field(), "refine_tolerance");
    }
  }
}

TEST(Accuracy, AnisotropicVoxels) {
  // 0.5 x 0.5 x 5 mm: the founding paper's section 3.3 case.
  PhantomScene s({160, 160, 24}, {0.5, 0.5, 5.0});
  for (const Projection& p : {test::projection(0, 0, 96, {0, 0, 0}, 1100, 750, 120),
                              test::projection(60, 30, 96, {0, 0, 0}, 1100, 750, 120)}) {
    const Image ref = render_trilinear_reference(*s.v, p, kAtt);
    const ErrorStats ray =
        test::measure("aniso raymarch", gpu(s.id, p, Method::raymarch).line_integral, ref);
    const ErrorStats sli =
        test::measure("aniso slices", gpu(s.id, p, Method::slices).line_integral, ref);
    const RenderResult seed_r = gpu(s.id, p, Method::seed);
    const ErrorStats seed = test::measure("aniso seed", seed_r.line_integral, ref);
    EXPECT_LT(ray.mean_rel, 2e-5);
    EXPECT_LT(ray.max_rel, 1e-4);
    EXPECT_LT(sli.mean_rel, 5e-4);
    EXPECT_LT(seed.mean_rel, 0.4);
    EXPECT_GT(seed.mean_rel, 0.02);
    if (seed_r.slice_axis == 2) {
      EXPECT_EQ(seed_r.slice_count, 24 * 10);  // 5 mm / 0.5 mm: 10 per slice
    }
  }
}

// Hard cases on the GPU methods: every output finite, misses exactly 0.
void expect_clean(const Image& img, const char* what) {
  for (double v : img.px) {
    ASSERT_TRUE(std::isfinite(v)) << what;
    ASSERT_GE(v, 0.0) << what;
  }
}

TEST(HardCases, RaysMissingTheVolumeAreExactlyZero) {
  auto v = test::random_volume({32, 32, 32}, {2, 2, 2}, -500, 500, 1);
  const int id = test::renderer().add_volume(v);
  // Isocentre 400 mm beside the volume: no ray meets it.
  const Projection p =
      test::projection(0, 0, 32, v->grid.box_centre_lps() + glm::dvec3(400, 0, 0), 1100, 750, 100);
  for (Method m : {Method::raymarch, Method::slices, Method::seed, Method::siddon})
    for (double x : gpu(id, p, m).line_integral.px) ASSERT_EQ(x, 0.0) << to_string(m);
  test::renderer().remove_volume(id);
}

TEST(HardCases, SourceInsideTheVolume) {
  auto v = test::random_volume({48, 48, 48}, {2, 2, 2}, -200, 600, 2);
  const int id = test::renderer().add_volume(v);
  // SOD 30 mm: the source sits inside the 96 mm box.
  const Projection p = test::projection(20, 10, 48, v->grid.box_centre_lps(), 400, 30, 200);
  const Image ref = render_trilinear_reference(*v, p, kAtt);
  const ErrorStats ray =
      test::measure("source inside: raymarch", gpu(id, p, Method::raymarch).line_integral, ref);
  const ErrorStats sli =
      test::measure("source inside: slices", gpu(id, p, Method::slices).line_integral, ref);
  EXPECT_LT(ray.mean_rel, 1e-3);
  EXPECT_LT(sli.mean_rel, 5e-3);
  expect_clean(gpu(id, p, Method::seed).line_integral, "seed");
  test::renderer().remove_volume(id);
}

TEST(HardCases, AxisAlignedAndExtremeAngles) {
  // +-180 and 90 degrees put rays exactly parallel to voxel planes (the central ray along an
  // axis, rows and columns in planes of the grid).
  auto v = test::random_volume({40, 36, 30}, {2, 2, 3}, -1000, 1200, 4);
  const int id = test::renderer().add_volume(v);
  for (auto [a, b] :
       {std::pair{180.0, 0.0}, {-180.0, 0.0}, {90.0, 0.0}, {0.0, 90.0}, {-90.0, -90.0}}) {
    const Projection p = test::projection(a, b, 40, v->grid.box_centre_lps(), 1100, 750, 200);
    const Image ref = render_trilinear_reference(*v, p, kAtt);
    const ErrorStats ray = compare(gpu(id, p, Method::raymarch).line_integral, ref);
    const ErrorStats sli = compare(gpu(id, p, Method::slices).line_integral, ref);
    EXPECT_LT(ray.mean_rel, 1e-3) << a << "," << b;
    EXPECT_LT(sli.mean_rel, 1e-2) << a << "," << b;
    expect_clean(gpu(id, p, Method::seed).line_integral, "seed");
  }
  test::renderer().remove_volume(id);
}

TEST(HardCases, TinyVolumes) {
  for (glm::ivec3 dims : {glm::ivec3(1, 1, 1), glm::ivec3(1, 17, 1)}) {
    auto v = test::uniform_volume(dims, {20, 5, 20}, 500);
    const int id = test::renderer().add_volume(v);
    const Projection p = test::projection(25, 15, 24, v->grid.box_centre_lps(), 1100, 750, 150);
    const Image ref = render_siddon(*v, p, kAtt);  // uniform: voxel-constant = trilinear
    EXPECT_LT(compare(gpu(id, p, Method::raymarch).line_integral, ref, 1e-3).max_rel, 2e-3);
    EXPECT_LT(compare(gpu(id, p, Method::slices).line_integral, ref, 1e-3).max_rel, 2e-3);
    EXPECT_LT(compare(render_trilinear_reference(*v, p, kAtt), ref, 1e-3).max_rel, 1e-9);
    expect_clean(gpu(id, p, Method::seed).line_integral, "seed");
    test::renderer().remove_volume(id);
  }
}

TEST(HardCases, MetalAndDensePaths) {
  // HU 30000 over 400 mm: p ~ 250, I = exp(-p) underflows to 0 in float; nothing is NaN.
  auto v = test::uniform_volume({40, 40, 40}, {10, 10, 10}, 30000);
  const int id = test::renderer().add_volume(v);
  const Projection p = test::projection(30, 20, 16, v->grid.box_centre_lps(), 1100, 750, 80);
  const Image ref = render_siddon(*v, p, kAtt);
  for (Method m : {Method::raymarch, Method::slices, Method::seed}) {
    const Image img = gpu(id, p, m).line_integral;
    expect_clean(img, to_string(m));
    // seed's 8-bit framebuffer bottoms out at I = 1/510 (its saturation); the others reach 0.
    const double floor = m == Method::seed ? 2.5e-3 : 1e-30;
    for (double x : intensity_image(img).px) ASSERT_TRUE(std::isfinite(x) && x >= 0.0 && x < floor);
    for (double x : display_image(img, {}).px) ASSERT_TRUE(std::isfinite(x));
  }
  EXPECT_LT(compare(gpu(id, p, Method::raymarch).line_integral, ref).mean_rel, 1e-3);
  // 16-bit textures hold 30000 HU exactly: the metal value is not clipped.
  EXPECT_GT(gpu(id, p, Method::raymarch).line_integral.px[0], 200.0);
  test::renderer().remove_volume(id);
}

TEST(HardCases, PaddingIsAirOnTheGpu) {
  auto v = test::random_volume({24, 24, 24}, {2, 2, 2}, -100, 300, 6);
  auto padded = std::make_shared<Volume>(*v);
  for (std::size_t n = 0; n < v->hu.size(); ++n)
    if (n % 24 < 5) v->hu[n] = -1024, padded->hu[n] = -3024;
  const int a = test::renderer().add_volume(v), b = test::renderer().add_volume(padded);
  const Projection p = test::projection(90, 0, 32, v->grid.box_centre_lps(), 1100, 750, 120);
  for (Method m : {Method::raymarch, Method::slices, Method::seed})
    EXPECT_EQ(gpu(a, p, m).line_integral.px, gpu(b, p, m).line_integral.px) << to_string(m);
  test::renderer().remove_volume(a);
  test::renderer().remove_volume(b);
}

TEST(Renderer, HoldsSeveralVolumesAndReportsTheirMemory) {
  auto a = test::uniform_volume({64, 32, 16}, {1, 1, 1}, 0);
  auto b = test::uniform_volume({10, 10, 10}, {1, 1, 1}, 0);
  const int ia = test::renderer().add_volume(a), ib = test::renderer().add_volume(b);
  // 2 bytes per voxel plus one byte per 8x8x8 brick (0.2 % more: the goal allows 5 %).
  EXPECT_EQ(test::renderer().gpu_bytes(ia), 64u * 32 * 16 * 2 + 8 * 4 * 2);
  EXPECT_EQ(test::renderer().gpu_bytes(ib), 2000u + 2 * 2 * 2);
  test::renderer().remove_volume(ia);
  EXPECT_THROW(test::renderer().gpu_bytes(ia), std::invalid_argument);
  test::renderer().remove_volume(ib);
  std::printf("  GL_RENDERER %s, %s\n", test::renderer().gl_renderer().c_str(),
              test::renderer().egl_platform().c_str());
}

TEST(Renderer, ChangingAttenuationNeedsNoReupload) {
  auto v = test::random_volume({24, 24, 24}, {2, 2, 2}, -1000, 1000, 8);
  const int id = test::renderer().add_volume(v);
  const Projection p = test::projection(10, 5, 24, v->grid.box_centre_lps(), 1100, 750, 100);
  for (const Attenuation& att :
       {Attenuation::water_linear_kev(50), Attenuation::water_bone_kev(70)}) {
    RenderSettings s;
    s.attenuation = att;
    const ErrorStats e = compare(test::renderer().render(id, p, s).line_integral,
                                 render_trilinear_reference(*v, p, att));
    EXPECT_LT(e.mean_rel, 1e-3) << att.describe();
  }
  test::renderer().remove_volume(id);
}

}  // namespace
}  // namespace fluoro

namespace fluoro {
namespace {

TEST(CpuSlices, MatchesTheGpuSlicesIntegral) {
  // The same integral on the CPU: equal to the GPU slices method up to float rounding, at
  // oblique poses, with planes through voxel centres and between them, and with the LUT path.
  PhantomScene s({96, 96, 88});
  for (const Projection& p : poses(*s.v, 64)) {
    for (double step : {1.0, 0.5}) {
      for (const Attenuation& att : {kAtt, Attenuation::water_bone_kev(60)}) {
        RenderSettings rs;
        rs.attenuation = att;
        rs.step = step;
        rs.method = Method::slices;
        const Image gpu_img = test::renderer().render(s.id, p, rs).line_integral;
        rs.method = Method::cpu_slices;
        const RenderResult cpu = test::renderer().render(s.id, p, rs);
        const ErrorStats e = test::measure("slices-cpu vs slices, step " + std::to_string(step),
                                           cpu.line_integral, gpu_img);
        EXPECT_LT(e.max_rel, 2e-4);
        EXPECT_LT(e.mean_rel, 2e-5);
      }
    }
  }
  // And source inside the volume, through the partial-slab path.
  const Projection inside = test::projection(20, 10, 48, s.v->grid.box_centre_lps(), 400, 30, 200);
  RenderSettings rs;
  rs.method = Method::cpu_slices;
  const Image ref = render_trilinear_reference(*s.v, inside, kAtt);
  EXPECT_LT(test::measure("slices-cpu, source inside",
                          test::renderer().render(s.id, inside, rs).line_integral, ref)
                .mean_rel,
            5e-3);
}

TEST(Optimisations, DoNotChangeTheResult) {
  // Empty-space skipping and the LUT-free mu are speed-ups only: every combination gives the
  // same image, for every attenuation model, on the phantom (air around the body).
  PhantomScene s({96, 96, 88});
  const Projection p = test::projection(35, -20, 64, s.v->grid.box_centre_lps(), 1100, 750, 400);
  for (const Attenuation& att : {kAtt, Attenuation::water_bone_kev(60),
                                 Attenuation::materials(MaterialModel::from_ct(), 47)})
    for (Method m : {Method::raymarch, Method::slices, Method::seed}) {
      RenderSettings base;
      base.method = m;
      base.attenuation = att;
      base.skip_empty = false;
      base.linear_mu = false;
      const Image ref = test::renderer().render(s.id, p, base).line_integral;
      for (int variant = 1; variant < 4; ++variant) {
        RenderSettings v = base;
        v.skip_empty = variant & 1;
        v.linear_mu = variant & 2;
        const ErrorStats e = compare(test::renderer().render(s.id, p, v).line_integral, ref);
        EXPECT_LT(e.max_rel, m == Method::seed ? 1e-2 : 1e-5)
            << to_string(m) << " variant " << variant << ", " << att.describe();
        EXPECT_LT(e.max_abs, m == Method::seed ? 2e-2 : 1e-4)
            << to_string(m) << " variant " << variant << ", " << att.describe();
      }
    }
}

}  // namespace
}  // namespace fluoro

namespace fluoro {
namespace {

TEST(Renderer, UnchangedFramesReuseTheStaticAnatomy) {
  auto v = test::random_volume({32, 32, 32}, {2, 2, 2}, -500, 800, 12);
  const int id = test::renderer().add_volume(v);
  const Projection p = test::projection(10, 5, 32, v->grid.box_centre_lps(), 1100, 750, 120);
  RenderSettings s;
  const RenderResult a = test::renderer().render(id, p, s);
  const RenderResult b = test::renderer().render(id, p, s);
  EXPECT_FALSE(a.reused);
  EXPECT_TRUE(b.reused);
  EXPECT_EQ(b.render_ms, 0.0);
  EXPECT_EQ(a.line_integral.px, b.line_integral.px);
  // Any change renders afresh: the pose, a setting, or reuse switched off.
  const RenderResult c = test::renderer().render(
      id, test::projection(11, 5, 32, v->grid.box_centre_lps(), 1100, 750, 120), s);
  EXPECT_FALSE(c.reused);
  s.step = 0.25;
  EXPECT_FALSE(test::renderer().render(id, p, s).reused);
  s.reuse_unchanged = false;
  EXPECT_FALSE(test::renderer().render(id, p, s).reused);
  test::renderer().remove_volume(id);
}

}  // namespace
}  // namespace fluoro
