// Devices (devices.h): the exact chord reference against closed forms; the GPU pass against
// both (one ray per pixel) for straight wires, walls, bends, crossings, devices outside the CT
// box or behind the source; against a voxelised catheter at an oblique pose; the pixel
// footprint keeping a sub-pixel wire's signal (no flicker) and integrated exactly at caps
// (a closed form), joints (brute force over the union), bands and curved wires; the materials
// against NIST's tables; the polychromatic sum; the refusals.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <map>

#include "fluoro/renderer/devices.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/spectrum.h"
#include "support/renderer.h"

namespace fluoro {
namespace {

using glm::dvec3;

// ---- Closed forms ----------------------------------------------------------------------------

// Chord of the line a -> b (clipped to it) through an infinite cylinder (axis point c, unit
// direction e, radius r): 2 sqrt(r^2 - b^2) / sin(theta) for the ray-axis distance b.
double infinite_chord(dvec3 a, dvec3 b, dvec3 c, dvec3 e, double r) {
  const dvec3 D = glm::normalize(b - a);
  const dvec3 n = glm::cross(D, e);
  const double s = glm::length(n);
  const double dist = std::abs(glm::dot(a - c, n / s));
  if (dist >= r) return 0;
  return 2 * std::sqrt(r * r - dist * dist) / s;
}

DeviceTube tube(std::vector<dvec3> points, double outer, double inner = 0,
                std::string material = "nitinol") {
  DeviceTube t;
  t.points = std::move(points);
  t.outer_mm = outer;
  t.inner_mm = inner;
  t.material = std::move(material);
  return t;
}

TEST(DeviceChords, PerpendicularWireMatchesTheCircle) {
  const double r = 0.445;
  const DeviceTube wire = tube({{-50, 0, 0}, {50, 0, 0}}, 2 * r);
  for (double b : {0.0, 0.1, 0.2, 0.3, 0.4, 0.44}) {
    const double want = 2 * std::sqrt(r * r - b * b);
    const double got = chord_mm(wire, {3, 100, b}, {3, -100, b});
    EXPECT_NEAR(got / want - 1, 0, 1e-9) << "b " << b;
  }
  EXPECT_EQ(chord_mm(wire, {3, 100, 0.5}, {3, -100, 0.5}), 0.0);
  // Along the axis: the flat caps, the whole length; clipped to the segment given.
  EXPECT_NEAR(chord_mm(wire, {-80, 0, 0.1}, {80, 0, 0.1}), 100.0, 1e-9);
  EXPECT_NEAR(chord_mm(wire, {-80, 0, 0.1}, {10, 0, 0.1}), 60.0, 1e-9);
}

TEST(DeviceChords, AWallIsTheOuterLessTheInner) {
  const double ro = 0.835, ri = 0.535;
  const DeviceTube cath = tube({{0, 0, -30}, {0, 0, 30}}, 2 * ro, 2 * ri, "pebax_baso4_30");
  for (double b : {0.0, 0.3, 0.53, 0.6, 0.8}) {
    const double want =
        2 * std::sqrt(ro * ro - b * b) - (b < ri ? 2 * std::sqrt(ri * ri - b * b) : 0);
    EXPECT_NEAR(chord_mm(cath, {b, -9, 1}, {b, 9, 1}), want, 1e-9 * ro) << "b " << b;
  }
}

TEST(DeviceChords, ABendNeitherOverlapsNorGaps) {
  // A 60 degree bend at the origin, in the z = 0 plane; rays along z. Inside the tube a ray
  // meets 2 sqrt(r^2 - d^2), d the distance to the axis of the segment on whose side of the
  // bisector plane it lies: on the outside corner too (a mitred joint), never twice.
  const double r = 1.0, turn = M_PI / 3;
  const dvec3 e1(1, 0, 0), e2(std::cos(turn), std::sin(turn), 0);
  const DeviceTube bent = tube({-20.0 * e1, {0, 0, 0}, 20.0 * e2}, 2 * r);
  const dvec3 bis = glm::normalize(e1 + e2);
  int inside = 0;
  for (double x = -2; x <= 2; x += 0.05)
    for (double y = -2; y <= 2; y += 0.05) {
      const dvec3 q(x, y, 0);
      const bool first = glm::dot(q, bis) <= 0;
      const dvec3 e = first ? e1 : e2;
      const double along = glm::dot(q, e);
      const double d = glm::length(q - along * e);
      const double want = d < r ? 2 * std::sqrt(r * r - d * d) : 0;
      const double got = chord_mm(bent, {x, y, -5}, {x, y, 5});
      ASSERT_NEAR(got, want, 1e-6) << x << ", " << y;  // sqrt's slope at the edge
      inside += want > 0;
    }
  EXPECT_GT(inside, 1000);
}

TEST(DeviceChords, AJointOnAStraightLineCountsOnce) {
  const DeviceTube one = tube({{-10, 0, 0}, {10, 0, 0}}, 0.9);
  const DeviceTube split = tube({{-10, 0, 0}, {0.003, 0, 0}, {10, 0, 0}}, 0.9);
  for (double x : {-0.3, 0.0, 0.003, 0.2})
    for (dvec3 dir : {dvec3(0.3, 1, 0.1), dvec3(1, 0.02, 0.01), dvec3(-0.7, 0.7, 0.05)}) {
      const dvec3 a = dvec3(x, 0, 0.1) - 50.0 * dir, b = dvec3(x, 0, 0.1) + 50.0 * dir;
      EXPECT_NEAR(chord_mm(split, a, b), chord_mm(one, a, b), 1e-9);
    }
}

// ---- The GPU pass, one ray per pixel -----------------------------------------------------------

struct Scene {
  std::shared_ptr<Volume> air = test::uniform_volume({8, 8, 8}, {1, 1, 1}, -1000);
  int id = test::renderer().add_volume(air);
  ~Scene() { test::renderer().remove_volume(id); }

  Image render(const std::vector<DeviceTube>& tubes, const Projection& p, bool footprint = false,
               RenderSettings s = {}) {
    auto scene = std::make_shared<DeviceScene>();
    scene->tubes = tubes;
    s.reuse_unchanged = false;
    s.attenuation = Attenuation::water_linear_kev(60);
    s.devices.scene = scene;
    s.devices.footprint = footprint;
    return test::renderer().render(id, p, s).line_integral;
  }
};

double mu60(const std::string& material) {
  const DeviceMaterial& m = device_material(material);
  return mass_attenuation(m, 60) * m.density_g_cm3 / 10;  // mm^-1
}

// Every pixel against `want` (mm of material): relative 1e-4 where the chord is more than 2 %
// of the diameter (closer to the edge a chord is ill-conditioned in the ray's position),
// absolute 1e-4 of the diameter elsewhere. Returns the pixels checked.
template <class Want>
int expect_chords(const Image& img, const Projection& p, double mu, double diameter, Want want) {
  int checked = 0;
  double worst = 0;
  for (int j = 0; j < img.rows; ++j)
    for (int i = 0; i < img.cols; ++i) {
      const double w = want(p.source, p.pixel_centre(i, j));
      const double got = img.at(i, j) / mu;
      if (w > 0.02 * diameter) {
        worst = std::max(worst, std::abs(got / w - 1));
        EXPECT_NEAR(got / w - 1, 0, 1e-4)
            << "pixel " << i << ", " << j << ": " << got << " vs " << w;
        ++checked;
      } else {
        EXPECT_NEAR(got, w, 1e-4 * diameter) << "pixel " << i << ", " << j;
      }
    }
  std::printf("  %d pixels through the device, worst relative error %.2e\n", checked, worst);
  return checked;
}

TEST(DevicePass, AStraightWireMatchesTheClosedForm) {
  Scene sc;
  const double d = 0.89;
  const Projection p = test::projection(0, 0, 64, {0, 0, 0}, 1100, 750, 10);
  const Image img = sc.render({tube({{-200, 0, 0.03}, {200, 0, 0.03}}, d)}, p);
  EXPECT_GT(expect_chords(img, p, mu60("nitinol"), d,
                          [&](dvec3 a, dvec3 b) {
                            return infinite_chord(a, b, {0, 0, 0.03}, {1, 0, 0}, d / 2);
                          }),
            300);
}

TEST(DevicePass, ACatheterWallMatchesTheClosedForm) {
  Scene sc;
  const double ro = 0.835, ri = 0.535;
  const Projection p = test::projection(30, 10, 64, {0, 0, 0}, 1100, 750, 12);
  const dvec3 e = glm::normalize(dvec3(0.2, 0.1, 1));
  const Image img = sc.render({tube({-100.0 * e, 100.0 * e}, 2 * ro, 2 * ri, "pebax_baso4_30")}, p);
  EXPECT_GT(
      expect_chords(
          img, p, mu60("pebax_baso4_30"), 2 * ro,
          [&](dvec3 a, dvec3 b) {
            return infinite_chord(a, b, {0, 0, 0}, e, ro) - infinite_chord(a, b, {0, 0, 0}, e, ri);
          }),
      300);
}

TEST(DevicePass, AlongTheAxisTheRayCrossesTheWholeLength) {
  Scene sc;
  // Beam direction at 0, 0 is -y; the central pixel of an odd detector looks along the axis.
  const Projection p = test::projection(0, 0, 63, {0, 0, 0}, 1100, 750, 10);
  const Image img = sc.render({tube({{0, 20, 0}, {0, -20, 0}}, 0.89)}, p);
  EXPECT_NEAR(img.at(31, 31) / mu60("nitinol") / 40.0 - 1, 0, 1e-4);
}

TEST(DevicePass, BendsCrossingsAndClippingMatchTheReference) {
  Scene sc;
  const Projection p = test::projection(20, -15, 64, {0, 0, 0}, 1100, 750, 14);
  std::vector<dvec3> arc;  // a catheter bending through 80 degrees in 40 joints
  for (int k = 0; k <= 40; ++k) {
    const double a = k * (80.0 / 40) * M_PI / 180;
    arc.push_back({-8 + 10 * std::sin(a), 2 * std::cos(a), 10 - 10 * std::cos(a)});
  }
  const std::vector<DeviceTube> tubes = {
      tube(arc, 1.67, 1.07, "pebax_baso4_30"),
      tube({{-40, 3, -3}, {0, 0, 0}, {40, -2, 4}}, 0.46, 0, "pt_w"),  // crosses the catheter
      // Mostly outside the 8 mm CT box at the origin.
      tube({{-30, -5, -2}, {30, 10, 2}}, 0.89, 0, "stainless_steel"),
  };
  for (const DeviceTube& t : tubes) {
    const double mu = mu60(t.material);
    std::printf("%s\n", t.material.c_str());
    expect_chords(sc.render({t}, p), p, mu, t.outer_mm,
                  [&](dvec3 a, dvec3 b) { return chord_mm(t, a, b); });
  }
  // Additive: the three together are the sum of their images.
  const Image all = sc.render(tubes, p);
  double worst = 0;
  for (int j = 0; j < 64; ++j)
    for (int i = 0; i < 64; ++i) {
      double want = 0;
      for (const DeviceTube& t : tubes)
        want += mu60(t.material) * chord_mm(t, p.source, p.pixel_centre(i, j));
      worst = std::max(worst, std::abs(all.at(i, j) - want));
    }
  EXPECT_LT(worst, 1e-5);
}

TEST(DevicePass, OnlyTheSourceToPixelSegmentCounts) {
  Scene sc;
  const Projection p = test::projection(0, 0, 63, {0, 0, 0}, 1100, 750, 10);
  // Source at y = 750, detector at y = -350 (beam along -y).
  const Image behind = sc.render({tube({{-50, 800, 0}, {50, 800, 0}}, 0.89)}, p);
  const Image beyond = sc.render({tube({{-50, -400, 0}, {50, -400, 0}}, 0.89)}, p);
  double peak = 0;
  for (float v : behind.px) peak = std::max(peak, double(v));
  for (float v : beyond.px) peak = std::max(peak, double(v));
  EXPECT_EQ(peak, 0.0);
  // A wire reaching from behind the source to 50 mm in front of it, on the central ray: the
  // ray starts inside it and crosses 50 mm.
  const Image through = sc.render({tube({{0, 800, 0}, {0, 700, 0}}, 0.89)}, p);
  EXPECT_NEAR(through.at(31, 31) / mu60("nitinol") / 50.0 - 1, 0, 1e-4);
}

// ---- An independent voxelised reference --------------------------------------------------------

TEST(DevicePass, ACurvedCatheterMatchesAVoxelisedOne) {
  Scene sc;
  // A quarter circle of 8 mm radius in 24 segments, 5 F (1.67 / 1.07 mm), seen obliquely.
  const double R = 8, ro = 0.835, ri = 0.535;
  const int n = 24;
  std::vector<dvec3> pts;
  for (int k = 0; k <= n; ++k) {
    const double a = k * (M_PI / 2) / n;
    pts.push_back({R * std::cos(a) - 4, R * std::sin(a) - 4, 0.5 * std::sin(3 * a)});
  }
  const DeviceTube cath = tube(pts, 2 * ro, 2 * ri, "pebax_baso4_30");
  const Projection p = test::projection(35, 25, 48, {0, 0, 0}, 1100, 750, 20);
  const Image img = sc.render({cath}, p);

  // The voxel grid: 0.04 mm voxels over the catheter's box, each voxel's fraction inside from
  // 3^3 point tests against the polyline tube (the segment whose planes hold the point, then its
  // distance to that axis), integrated along each ray by trilinear sampling every 0.01 mm.
  const double h = 0.04;
  const dvec3 lo(-4 - ro - 0.1, -4 - ro - 0.1, -1.5), hi(4 + ro + 0.1, 4 + ro + 0.1, 1.5);
  const glm::ivec3 dims = glm::ivec3(glm::ceil((hi - lo) / h)) + 1;
  auto inside = [&](dvec3 q) {
    // Only the segments near the point's angle about the arc's centre can hold it.
    const double angle = std::atan2(q.y + 4, q.x + 4);
    const int near = int(std::floor(angle / (M_PI / 2) * n));
    for (int k = std::max(0, near - 2); k < std::min(n, near + 3); ++k) {
      const dvec3 a = pts[k], b = pts[k + 1], e = glm::normalize(b - a);
      const dvec3 e0 = k ? glm::normalize(glm::normalize(a - pts[k - 1]) + e) : e;
      const dvec3 e1 = k + 1 < n ? glm::normalize(e + glm::normalize(pts[k + 2] - b)) : e;
      if (glm::dot(q - a, e0) < 0 || glm::dot(q - b, e1) > 0) continue;
      const double d = glm::length((q - a) - glm::dot(q - a, e) * e);
      return d <= ro && d >= ri;
    }
    return false;
  };
  std::vector<float> frac(std::size_t(dims.x) * dims.y * dims.z, 0);
  for (int z = 0; z < dims.z; ++z)
    for (int y = 0; y < dims.y; ++y)
      for (int x = 0; x < dims.x; ++x) {
        const dvec3 c = lo + h * dvec3(x, y, z);
        if (std::abs(c.z) > 1.4) continue;
        int in = 0;
        for (int s = 0; s < 27; ++s)
          in += inside(c + h * (dvec3(s % 3, (s / 3) % 3, s / 9) - 1.0) / 3.0);
        frac[(std::size_t(z) * dims.y + y) * dims.x + x] = in / 27.0f;
      }
  auto sample = [&](dvec3 q) {
    const dvec3 g = (q - lo) / h;
    const glm::ivec3 i0 = glm::ivec3(glm::floor(g));
    if (glm::any(glm::lessThan(i0, glm::ivec3(0))) || glm::any(glm::greaterThanEqual(i0 + 1, dims)))
      return 0.0;
    const dvec3 f = g - dvec3(i0);
    double v = 0;
    for (int c = 0; c < 8; ++c) {
      const glm::ivec3 o(c & 1, (c >> 1) & 1, c >> 2);
      const glm::ivec3 q3 = i0 + o;
      const double w = (o.x ? f.x : 1 - f.x) * (o.y ? f.y : 1 - f.y) * (o.z ? f.z : 1 - f.z);
      v += w * frac[(std::size_t(q3.z) * dims.y + q3.y) * dims.x + q3.x];
    }
    return v;
  };
  double sum_ref = 0, sum_gpu = 0, abs_err = 0, peak = 0;
  const double mu = mu60("pebax_baso4_30");
  for (int j = 0; j < img.rows; ++j)
    for (int i = 0; i < img.cols; ++i) {
      const dvec3 a = p.source, b = p.pixel_centre(i, j), e = glm::normalize(b - a);
      // The ray's stretch through the grid's box.
      double t0 = 0, t1 = glm::length(b - a);
      for (int k = 0; k < 3; ++k) {
        const double ta = (lo[k] - a[k]) / e[k], tb = (hi[k] - a[k]) / e[k];
        t0 = std::max(t0, std::min(ta, tb));
        t1 = std::min(t1, std::max(ta, tb));
      }
      double ref = 0;
      for (double t = t0 + 0.005; t < t1; t += 0.01) ref += 0.01 * sample(a + t * e);
      const double gpu = img.at(i, j) / mu;
      sum_ref += ref;
      sum_gpu += gpu;
      abs_err += std::abs(gpu - ref);
      peak = std::max(peak, ref);
    }
  std::printf(
      "  voxelised %.4f mm.px, GPU %.4f (ratio %.5f); mean |error| %.4f of the peak %.3f mm\n",
      sum_ref, sum_gpu, sum_gpu / sum_ref, abs_err / img.px.size() / peak, peak);
  // The footprint integrates the same chords over each pixel: the same total, up to the
  // ray-per-pixel sum's own sampling error.
  const Image fp = sc.render({cath}, p, true);
  double sum_fp = 0;
  for (float v : fp.px) sum_fp += v / mu;
  std::printf("  footprint total %.4f mm.px (ratio to the voxelised %.5f)\n", sum_fp,
              sum_fp / sum_ref);
  EXPECT_NEAR(sum_fp / sum_ref, 1.0, 0.005);
  EXPECT_GT(peak, 1.0);
  EXPECT_NEAR(sum_gpu / sum_ref, 1.0, 0.01);
  EXPECT_LT(abs_err / img.px.size() / peak, 0.01);
}

// ---- The footprint: no flicker ----------------------------------------------------------------

struct Profile {
  double total = 0, centre = 0, sigma = 0;
};
// Moments across a horizontal wire: per column the rows' centroid and spread, averaged.
Profile across_rows(const Image& img) {
  Profile pr;
  double m0 = 0, m1 = 0, m2 = 0;
  for (int j = 0; j < img.rows; ++j)
    for (int i = 8; i < img.cols - 8; ++i) {
      m0 += img.at(i, j);
      m1 += img.at(i, j) * j;
      m2 += img.at(i, j) * double(j) * j;
    }
  pr.total = m0;
  pr.centre = m1 / m0;
  pr.sigma = std::sqrt(m2 / m0 - pr.centre * pr.centre);
  return pr;
}

TEST(DeviceFootprint, ASubPixelWireKeepsItsSignal) {
  Scene sc;
  // A 0.014" wire (0.36 mm) about one pixel wide on the detector (magnification 1.47).
  const double d = 0.36, mag = 1100.0 / 750.0, pitch = d * mag;
  const int px = 64;
  const Projection p = test::projection(0, 0, px, {0, 0, 0}, 1100, 750, px * pitch);
  // Rows run along -z (v = u x d); a step of 0.1 px moves the wire 0.1 * pitch / mag in z.
  for (bool footprint : {true, false}) {
    double lo = 1e300, hi = 0, worst_centre = 0, smin = 1e300, smax = 0;
    for (int k = 0; k <= 10; ++k) {
      const double z = -0.1 * k * pitch / mag;
      const Image img = sc.render({tube({{-100, 0, z}, {100, 0, z}}, d)}, p, footprint);
      const Profile pr = across_rows(img);
      const double want_centre = p.project({0, 0, z}).y;
      lo = std::min(lo, pr.total);
      hi = std::max(hi, pr.total);
      smin = std::min(smin, pr.sigma);
      smax = std::max(smax, pr.sigma);
      worst_centre = std::max(worst_centre, std::abs(pr.centre - want_centre));
    }
    const double flicker = (hi - lo) / hi;
    std::printf(
        "  %s: total varies %.4f %%, centroid off by %.4f px at most, spread %.3f-%.3f px\n",
        footprint ? "footprint" : "one ray", 100 * flicker, worst_centre, smin, smax);
    if (footprint) {
      EXPECT_LT(flicker, 0.01);
      EXPECT_LT(worst_centre, 0.05);
      EXPECT_LT((smax - smin) / smax, 0.1);
    } else {
      EXPECT_GT(flicker, 0.05);  // what the footprint is for
    }
  }
}

TEST(DeviceFootprint, AnObliqueWireKeepsItsSignal) {
  Scene sc;
  const double d = 0.36, mag = 1100.0 / 750.0, pitch = d * mag;
  const Projection p = test::projection(0, 0, 64, {0, 0, 0}, 1100, 750, 64 * pitch);
  double lo = 1e300, hi = 0;
  for (int k = 0; k <= 10; ++k) {
    const double s = 0.1 * k * pitch / mag;
    const dvec3 e = glm::normalize(dvec3(1, 0.1, 0.6));
    const dvec3 c(0.5 * s, 0, s);
    const Image img = sc.render({tube({c - 200.0 * e, c + 200.0 * e}, d)}, p, true);
    double total = 0;
    for (float v : img.px) total += v;
    lo = std::min(lo, total);
    hi = std::max(hi, total);
  }
  std::printf("  oblique: total varies %.4f %%\n", 100 * (hi - lo) / hi);
  EXPECT_LT((hi - lo) / hi, 0.01);
}

// ---- Materials ----------------------------------------------------------------------------------

// mu/rho (cm^2/g) at 40, 60, 80 keV from NIST's tables (Hubbell and Seltzer, NIST SRD 126,
// physics.nist.gov/PhysRefData/XrayMassCoef/tab3.html), as copied in ehsteve/roentgen's
// roentgen/data/elements and oasys-kit/DabaxFiles' CrossSec_NISTxaamdi.dat (they agree).
// The 80 keV rows of Ta, W, Ir and Pt lie above their K edges.
const std::map<std::string, std::array<double, 3>> kNist = {
    {"H", {3.458E-01, 3.260E-01, 3.091E-01}},  {"C", {2.076E-01, 1.753E-01, 1.610E-01}},
    {"N", {2.288E-01, 1.817E-01, 1.639E-01}},  {"O", {2.585E-01, 1.907E-01, 1.678E-01}},
    {"Si", {7.012E-01, 3.207E-01, 2.228E-01}}, {"S", {9.872E-01, 4.053E-01, 2.585E-01}},
    {"Ti", {2.214E+00, 7.661E-01, 4.052E-01}}, {"Cr", {2.856E+00, 9.639E-01, 4.905E-01}},
    {"Mn", {3.169E+00, 1.060E+00, 5.306E-01}}, {"Fe", {3.629E+00, 1.205E+00, 5.952E-01}},
    {"Co", {3.981E+00, 1.314E+00, 6.414E-01}}, {"Ni", {4.600E+00, 1.512E+00, 7.306E-01}},
    {"Mo", {1.294E+01, 4.274E+00, 1.962E+00}}, {"I", {2.210E+01, 7.579E+00, 3.510E+00}},
    {"Ba", {2.457E+01, 8.511E+00, 3.963E+00}}, {"Ta", {1.025E+01, 3.569E+00, 7.587E+00}},
    {"W", {1.067E+01, 3.713E+00, 7.810E+00}},  {"Ir", {1.199E+01, 4.176E+00, 8.585E+00}},
    {"Pt", {1.245E+01, 4.339E+00, 8.731E+00}},
};
// Element mass fractions of the compounds the catalogue names (standard atomic weights).
// A braided stent (what fluorod makes of a `stent` device: wires of each hand, the right-handed
// a wire's thickness outside the left-handed, so none overlaps another): with the footprint, the
// image's integral over the detector, taken back to the isocentre plane, is mu times the wires'
// volume (each a mitred tube: its centreline's length times its cross-section).
// ---- The footprint integrated exactly: caps, joints, bands ------------------------------------

// The tent-weighted mean chord across a straight rod seen broadside in a parallel beam, in
// closed form: the integral of (1 - |s|) 2 sqrt(r^2 - (x0 + p s)^2) over s in [-1, 1] (p mm per
// pixel, x0 the axis's offset from the pixel centre), from the antiderivatives of
// sqrt(r^2 - x^2) and x sqrt(r^2 - x^2).
double tent_chord(double x0, double p, double r) {
  auto G0 = [&](double x) {  // of 2 sqrt(r^2 - x^2)
    x = std::clamp(x, -r, r);
    return x * std::sqrt(r * r - x * x) + r * r * std::asin(x / r);
  };
  auto G1 = [&](double x) {  // of 2 x sqrt(r^2 - x^2)
    x = std::clamp(x, -r, r);
    return -2.0 / 3.0 * std::pow(r * r - x * x, 1.5);
  };
  // s = (x - x0) / p; weight 1 + s on [x0 - p, x0], 1 - s on [x0, x0 + p].
  const double a = x0 - p, b = x0, c = x0 + p;
  const double left = (1 - x0 / p) * (G0(b) - G0(a)) + (G1(b) - G1(a)) / p;
  const double right = (1 + x0 / p) * (G0(c) - G0(b)) - (G1(c) - G1(b)) / p;
  return (left + right) / p;
}

// A beam from 5 m (the longest SID a pose takes) onto a 24 mm detector: parallel to 3e-4 rad
// at most, so the closed forms hold near the central ray to second order in that (1e-7).
constexpr double kFar = 5000;

TEST(DeviceFootprint, AFlatCapMatchesTheClosedForm) {
  // A rod along the columns ending in a flat cap, seen broadside: its image is the tent's
  // closed form across times the part of the pixel's box (along) short of the cap. The cap moves
  // through a pixel in 0.1 px steps.
  Scene sc;
  const int px = 24;
  const double det = 24, pitch = det / px * (kFar - 1000) / kFar;  // mm per pixel at the rod
  const Projection p = test::projection(0, 0, px, {0, 0, 0}, kFar, kFar - 1000, det);
  const double r = 0.9, mu = mu60("nitinol");
  double worst = 0, peak = 0;
  for (int k = 0; k <= 10; ++k) {
    const double cap = 0.3 + 0.1 * k * pitch, z0 = 0.37 * pitch;
    const Image img = sc.render({tube({{-40, 0, z0}, {cap, 0, z0}}, 2 * r)}, p, true);
    const glm::dvec2 c = p.project({cap, 0, z0});
    const double du = p.project({cap + 1, 0, z0}).x - c.x;  // the rod runs towards -du
    for (int j = 0; j < px; ++j)
      for (int i = 0; i < px; ++i) {
        const double along = std::clamp(du > 0 ? c.x - (i - 0.5) : (i + 0.5) - c.x, 0.0, 1.0);
        const double want = along * tent_chord((j - c.y) * pitch, pitch, r);
        peak = std::max(peak, want);
        worst = std::max(worst, std::abs(img.at(i, j) / mu - want));
      }
  }
  std::printf("  flat cap, 11 positions: worst pixel %.2e of the peak (%.4f mm)\n", worst / peak,
              peak);
  EXPECT_LT(worst / peak, 1e-4);
}

// The footprint integral of pixel (i, j) by brute force: the mean of chord_mm over an n x 2n
// grid of rays across the box (along `er`) and the tent (along `es`). Exact to O(1/n^2) where
// the chord is continuous (a tube's body, its joints); a cap is a step, and takes closed forms.
double brute_footprint(const std::vector<DeviceTube>& tubes, const Projection& p, int i, int j,
                       bool across_v, int n) {
  const double pu = p.detector.width_mm / p.detector.cols;
  const dvec3 er = across_v ? pu * p.u : pu * p.v, es = across_v ? pu * p.v : pu * p.u;
  const dvec3 X = p.pixel_centre(i, j);
  double sum = 0;
  for (int a = 0; a < n; ++a)
    for (int b = 0; b < 2 * n; ++b) {
      const double u = -0.5 + (a + 0.5) / n, s = -1 + (b + 0.5) / n;
      for (const DeviceTube& t : tubes)
        sum += (1 - std::abs(s)) * chord_mm(t, p.source, X + u * er + s * es);
    }
  return sum / (n * n);
}

TEST(DeviceFootprint, MitredJointsMatchTheReference) {
  // A rod bent symmetrically about the columns (both segments then take the same box axis),
  // in the detector's plane (the joint's rim seen edge-on: for each segment its shadow is a
  // step) and in an oblique view: the image against the footprint integrated by brute force
  // over the union, which is continuous across the joint.
  Scene sc;
  const int px = 24;
  const double r = 0.3, mu = mu60("nitinol");
  for (bool oblique : {false, true})
    for (double turn : {1.0, 5.0, 10.0, 20.0, 60.0, 89.0}) {
      const Projection p = oblique ? test::projection(23, -17, px, {0, 0, 0}, 1100, 750, 14)
                                   : test::projection(0, 0, px, {0, 0, 0}, kFar, kFar - 1000, 24);
      const double a = 0.5 * turn * M_PI / 180;
      const dvec3 j0(0.11, 0, 0.07), e1(std::cos(a), 0, -std::sin(a)),
          e2(std::cos(a), 0, std::sin(a));
      const std::vector<DeviceTube> t = {tube({j0 - 30.0 * e1, j0, j0 + 30.0 * e2}, 2 * r)};
      auto along_u = [&](dvec3 e) {
        return std::abs(glm::dot(e, p.u)) >= std::abs(glm::dot(e, p.v));
      };
      if (along_u(e1) != along_u(e2)) continue;  // (oblique at 89: the segments' boxes differ)
      const Image img = sc.render(t, p, true);
      const glm::dvec2 q = p.project(j0);
      double worst = 0, peak = 0;
      for (int j = int(q.y) - 3; j <= int(q.y) + 3; ++j)
        for (int i = int(q.x) - 3; i <= int(q.x) + 3; ++i) {
          const double want = brute_footprint(t, p, i, j, along_u(e1), 100);
          peak = std::max(peak, want);
          worst = std::max(worst, std::abs(img.at(i, j) / mu - want));
        }
      std::printf("  %s joint of %4.0f deg: worst pixel %.2e of the peak\n",
                  oblique ? "oblique " : "edge-on", turn, worst / peak);
      // A joint cut at (over 20 degrees) is exact to 1e-3 of the peak; one integrated across
      // (device_pass.cpp) errs by its crease, about 2e-4 of the peak per degree edge-on (4.0e-3
      // at 20), a quarter of that oblique. The bound: 0.5 % of the peak.
      EXPECT_LT(worst / peak, turn > 20 ? 1e-3 : 5e-3);
    }
}

// A 1 mm Pt-Ir band on a 5 F catheter (a ring 0.05 mm thick), advanced along its axis in 0.1 px
// steps in a plane square to the beam (so its magnification stays): its image's total stays,
// and equals its volume's.
TEST(DeviceFootprint, AMarkerBandAdvancedAlongItsAxisHoldsStill) {
  Scene sc;
  const int px = 192;
  const double det = 300, mag = 1100.0 / 750.0, pitch = det / px / mag;  // mm per px at iso
  const Projection p = test::projection(0, 0, px, {0, 0, 0}, 1100, 750, det);
  const dvec3 e(std::cos(M_PI / 6), 0, std::sin(M_PI / 6));  // 30 degrees off the columns
  const double ro = 0.885, ri = 0.835, mu = mu60("pt_ir");
  const double volume = M_PI * (ro * ro - ri * ri) * 1.0;
  double lo = 1e300, hi = 0;
  for (int k = 0; k <= 10; ++k) {
    const dvec3 c = (0.3 + 0.1 * k * pitch) * e + dvec3(0, 0, 0.37 * pitch);
    const Image img = sc.render({tube({c, c + 1.0 * e}, 2 * ro, 2 * ri, "pt_ir")}, p, true);
    double total = 0;
    for (float v : img.px) total += v;
    total *= pitch * pitch / mu;
    lo = std::min(lo, total);
    hi = std::max(hi, total);
  }
  std::printf("  band: total varies %.4f %%, %.4f %% off its volume\n", 100 * (hi - lo) / hi,
              100 * (0.5 * (lo + hi) / volume - 1));
  EXPECT_LT((hi - lo) / hi, 1e-3);
  EXPECT_NEAR(0.5 * (lo + hi) / volume, 1, 1e-3);
}

// A curved 0.35 mm wire's 10 mm Pt-W tip (an arc of 15 mm radius, 20 joints of 1.9 degrees)
// moved in 0.1 px steps at 30 degrees to the columns, in a plane square to the beam: across the
// box (the rows here), where the tent keeps a profile's centroid, its image's centroid follows
// the projected shift. (Along the box it cannot: a box keeps a profile's total, not its
// centroid; that is the documented footprint.)
TEST(DeviceFootprint, ACurvedWiresCentroidFollowsItsShift) {
  Scene sc;
  const int px = 192;
  const double det = 300, mag = 1100.0 / 750.0, pitch = det / px / mag;
  const Projection p = test::projection(0, 0, px, {0, 0, 0}, 1100, 750, det);
  std::vector<dvec3> arc;
  for (int k = 0; k <= 20; ++k) {
    const double a = 10.0 / 15.0 * k / 20;
    arc.push_back({15 * std::sin(a), 0, 15 * (1 - std::cos(a))});
  }
  auto centroid = [&](const Image& img) {
    double m0 = 0, mx = 0, my = 0;
    for (int j = 0; j < img.rows; ++j)
      for (int i = 0; i < img.cols; ++i) {
        m0 += img.at(i, j);
        mx += img.at(i, j) * i;
        my += img.at(i, j) * j;
      }
    return glm::dvec2(mx / m0, my / m0);
  };
  const dvec3 step = 0.1 * pitch * dvec3(std::cos(M_PI / 6), 0, std::sin(M_PI / 6));
  glm::dvec2 first(0);
  double worst = 0;
  for (int k = 0; k <= 10; ++k) {
    std::vector<dvec3> moved = arc;
    for (dvec3& x : moved) x += double(k) * step;
    const Image im = sc.render({tube(moved, 0.35, 0, "pt_w")}, p, true);
    const glm::dvec2 c = centroid(im);
    if (k == 0) first = c;
    const glm::dvec2 want = p.project(double(k) * step) - p.project(dvec3(0));
    worst = std::max(worst, std::abs((c - first - want).y));
  }
  std::printf("  curved wire: centroid within %.4f px of its shift\n", worst);
  EXPECT_LT(worst, 0.005);
}

TEST(DeviceFootprint, ABraidedStentIntegratesToItsWiresVolume) {
  Scene sc;
  const double d = 8, w = 0.1, pitch = 6, mag = 1100.0 / 750.0;
  const int wires = 6, px = 256;
  const double det = 24;  // mm on the detector: the stent's 12 mm length, magnified, inside
  const Projection p = test::projection(0, 0, px, {0, 0, 0}, 1100, 750, det);
  std::vector<DeviceTube> tubes;
  double volume = 0;
  for (int k = 0; k < wires; ++k)
    for (bool left : {false, true}) {
      tubes.push_back(tube(helix_around({{-6, 0, 0}, {6, 0, 0}}, d + (left ? -w : w), pitch, 24,
                                        2 * M_PI * k / wires, left),
                           w, 0, "cocr"));
      volume += polyline_length(tubes.back().points) * M_PI * w * w / 4;
    }
  const Image img = sc.render(tubes, p, true);
  double sum = 0;
  for (double v : img.px) sum += v;
  const double pixel_at_iso = det / px / mag;
  const double got = sum * pixel_at_iso * pixel_at_iso / mu60("cocr");
  std::printf("  stent of %zu wires: integral %.5f mm^3, wires' volume %.5f mm^3 (%.4f %%)\n",
              tubes.size(), got, volume, 100 * (got / volume - 1));
  EXPECT_NEAR(got / volume - 1, 0, 5e-4);  // measured 0.007 %: the cone beam's depth spread
}

std::map<std::string, double> elements_of(const std::string& part) {
  const std::map<std::string, double> amu = {{"H", 1.008},   {"C", 12.011}, {"N", 14.007},
                                             {"O", 15.999},  {"S", 32.06},  {"Ba", 137.327},
                                             {"Ni", 58.693}, {"Ti", 47.867}};
  std::map<std::string, std::map<std::string, int>> formula = {
      {"C12H23NO", {{"C", 12}, {"H", 23}, {"N", 1}, {"O", 1}}},
      {"BaSO4", {{"Ba", 1}, {"S", 1}, {"O", 4}}},
  };
  if (!formula.count(part)) return {{part, 1.0}};
  double mass = 0;
  for (auto& [el, count] : formula[part]) mass += count * amu.at(el);
  std::map<std::string, double> w;
  for (auto& [el, count] : formula[part]) w[el] = count * amu.at(el) / mass;
  return w;
}

TEST(DeviceMaterials, MuOverRhoMatchesNist) {
  const double kev[3] = {40, 60, 80};
  for (const DeviceMaterial& m : device_materials()) {
    for (int e = 0; e < 3; ++e) {
      double want = 0;
      for (const auto& [part, w] : m.parts)
        for (const auto& [el, we] : elements_of(part)) want += w * we * kNist.at(el)[e];
      const double got = mass_attenuation(m, kev[e]);
      std::printf("  %-16s %2.0f keV: %8.4f cm^2/g (NIST %8.4f, %+.2f %%)\n", m.name.c_str(),
                  kev[e], got, want, 100 * (got / want - 1));
      EXPECT_NEAR(got / want, 1.0, 0.02) << m.name << " at " << kev[e] << " keV";
    }
  }
}

// ---- The polychromatic sum and coarse rays -----------------------------------------------------

TEST(DevicePass, APolychromaticBeamSumsTheDeviceOverTheSpectrum) {
  Scene sc;
  const Projection p = test::projection(10, 5, 48, {0, 0, 0}, 1100, 750, 12);
  const std::vector<DeviceTube> tubes = {
      tube({{-60, 0, 0}, {60, 0, 1}}, 0.89, 0, "pt_w"),
      tube({{0, -60, 2}, {1, 60, -2}}, 1.67, 1.07, "pebax_baso4_40")};
  const auto table = std::make_shared<SpectralTable>(Spectrum::tube({80, 2.5, 0.1, 2.0}));
  RenderSettings s;
  s.beam = Beam{table, MaterialModel::from_ct()};
  const Image img = sc.render(tubes, p, false, s);
  RenderSettings coarse = s;
  coarse.rays_per_voxel = 0.05;  // the anatomy on a coarse grid; devices stay at the pixels
  const Image img_coarse = sc.render(tubes, p, false, coarse);
  double worst = 0, worst_coarse = 0, peak = 0;
  for (int j = 0; j < 48; ++j)
    for (int i = 0; i < 48; ++i) {
      double sum = 0;
      for (std::size_t k = 0; k < table->mu_rho().size(); ++k) {
        double e = 0;
        for (const DeviceTube& t : tubes) {
          const DeviceMaterial& m = device_material(t.material);
          e += mass_attenuation(m, table->spectrum().kev[k]) * m.density_g_cm3 * 0.1 *
               chord_mm(t, p.source, p.pixel_centre(i, j));
        }
        sum += table->spectrum().fluence[k] * std::exp(-e);
      }
      const double want = -std::log(sum);
      peak = std::max(peak, want);
      worst = std::max(worst, std::abs(img.at(i, j) - want));
      worst_coarse = std::max(worst_coarse, std::abs(img_coarse.at(i, j) - want));
    }
  std::printf("  peak p %.3f; worst error %.2e (coarse rays %.2e)\n", peak, worst, worst_coarse);
  EXPECT_GT(peak, 0.3);
  EXPECT_LT(worst, 1e-4 * peak);
  EXPECT_LT(worst_coarse, 1e-4 * peak);
}

TEST(DevicePass, EveryMethodAddsTheDevices) {
  Scene sc;
  const Projection p = test::projection(0, 0, 32, {4, 4, 4}, 1100, 750, 10);
  const DeviceTube t = tube({{-50, 4, 4}, {50, 4, 4.1}}, 0.89, 0, "nitinol");
  RenderSettings base;
  const Image want = sc.render({t}, p, true, base);
  for (Method m : {Method::slices, Method::siddon, Method::cpu_slices}) {
    RenderSettings s;
    s.method = m;
    const Image got = sc.render({t}, p, true, s);
    double worst = 0;
    for (std::size_t k = 0; k < got.px.size(); ++k)
      worst = std::max(worst, double(std::abs(got.px[k] - want.px[k])));
    EXPECT_LT(worst, 1e-5) << to_string(m);
  }
}

// ---- A frame in bands of rows (issue 14: a long frame as short render-thread jobs) --------------

// Every band, put together, is the frame rendered whole: bit for bit, for each GPU method with
// a device crossing the bands, and for a polychromatic beam; what cannot go in bands says so.
TEST(RowBands, AFrameRenderedInBandsIsTheFrameRenderedWhole) {
  test::PhantomScene ph({48, 48, 40});
  Renderer& r = test::renderer();
  const Projection p = test::projection(20, -10, 45, ph.v->grid.box_centre_lps());
  const glm::dvec3 c = ph.v->grid.box_centre_lps();
  auto scene = std::make_shared<DeviceScene>();
  scene->tubes = {
      tube({c + dvec3(-80, 0, -90), c + dvec3(10, 5, 0), c + dvec3(60, -5, 90)}, 0.89, 0, "pt_w")};
  const std::vector<RowBand> bands = {{0, 13}, {13, 13}, {26, 11}, {37, 8}};
  auto check = [&](RenderSettings s, const std::string& what) {
    s.reuse_unchanged = false;
    const Image whole = r.render(ph.id, p, s).line_integral;
    Image joined(whole.cols, whole.rows, -1.0);
    for (const RowBand& b : bands) {
      const Image part = r.render(ph.id, p, s, b).line_integral;
      for (int j = 0; j < part.rows; ++j)
        for (int i = 0; i < part.cols; ++i) {
          const bool inside = j >= b.first && j < b.first + b.count;
          if (inside) {
            joined.at(i, j) = part.at(i, j);
          } else {
            ASSERT_EQ(part.at(i, j), 0.0) << what << ": row " << j << " outside band " << b.first;
          }
        }
    }
    double worst = 0, peak = 0;
    for (std::size_t k = 0; k < whole.px.size(); ++k) {
      worst = std::max(worst, std::abs(joined.px[k] - whole.px[k]));
      peak = std::max(peak, whole.px[k]);
    }
    std::printf("  %s: peak p %.3f, bands against whole %.1e\n", what.c_str(), peak, worst);
    EXPECT_GT(peak, 1.0) << what;
    EXPECT_EQ(worst, 0.0) << what;
  };
  for (Method m : {Method::raymarch, Method::slices, Method::seed}) {
    RenderSettings s;
    s.method = m;
    s.devices.scene = scene;
    check(s, std::string(to_string(m)) + " with a device");
  }
  RenderSettings poly;
  poly.beam = Beam{std::make_shared<SpectralTable>(Spectrum::tube({80, 2.5, 0.1, 2.0})),
                   MaterialModel::from_ct()};
  check(poly, "raymarch, polychromatic");

  auto refused = [&](RenderSettings s, RowBand b, const std::string& says) {
    s.reuse_unchanged = false;
    try {
      r.render(ph.id, p, s, b);
      ADD_FAILURE() << "accepted; expected: " << says;
    } catch (const InvalidSetting& e) {
      EXPECT_EQ(e.field(), "rows");
      EXPECT_NE(std::string(e.what()).find(says), std::string::npos) << e.what();
    }
  };
  refused({}, {40, 6}, "outside the detector's 45 rows");
  refused({}, {-1, 3}, "outside");
  refused({}, {3, -2}, "outside");
  RenderSettings cpu;
  cpu.method = Method::cpu_slices;
  refused(cpu, {0, 8}, "raymarch, slices or seed");
  RenderSettings coarse;
  coarse.rays_per_voxel = 1;
  refused(coarse, {0, 8}, "one ray per pixel");
  RenderSettings late = poly;
  late.devices.scene = scene;
  refused(late, {0, 8}, "polychromatic");
  // A band of an unchanged frame is that frame, reused (a superset of the band's rows).
  RenderSettings reuse;
  const RenderResult first = r.render(ph.id, p, reuse);
  const RenderResult again = r.render(ph.id, p, reuse, {8, 8});
  EXPECT_TRUE(again.reused);
  EXPECT_EQ(again.line_integral.px, first.line_integral.px);
}

// ---- Refusals -----------------------------------------------------------------------------------

void expect_refused(std::vector<DeviceTube> tubes, const std::string& says) {
  DeviceScene s;
  s.tubes = std::move(tubes);
  try {
    validate(s);
    ADD_FAILURE() << "accepted; expected: " << says;
  } catch (const InvalidSetting& e) {
    EXPECT_EQ(e.field(), "devices");
    EXPECT_NE(std::string(e.what()).find(says), std::string::npos) << e.what();
  }
}

TEST(DeviceScene, RefusesWhatCannotBeRendered) {
  const double nan = std::nan("");
  expect_refused({tube({{0, 0, 0}}, 0.9)}, "at least 2 points");
  expect_refused({tube({{0, 0, 0}, {nan, 0, 0}}, 0.9)}, "tube 0, point 1 is not finite");
  expect_refused({tube({{0, 0, 0}, {1, 0, 0}, {1, INFINITY, 0}}, 0.9)}, "point 2 is not finite");
  expect_refused({tube({{0, 0, 0}, {0, 0, 0}}, 0.9)}, "a segment shorter than");
  expect_refused({tube({{0, 0, 0}, {1, 0, 0}}, 0.9, 0.9)}, "inner diameter");
  expect_refused({tube({{0, 0, 0}, {1, 0, 0}}, 0.0)}, "outer diameter");
  expect_refused({tube({{0, 0, 0}, {1, 0, 0}}, 0.9, 0, "gold")}, "unknown material 'gold'");
  expect_refused({tube({{0, 0, 0}, {10, 0, 0}, {0, 1, 0}}, 0.9)}, "more than 90 degrees");
  // 80 degrees over 0.5 mm segments of a 2 mm rod: the planes cross inside the rod.
  expect_refused(
      {tube({{0, 0, 0}, {0.5, 0, 0}, {0.5 + 0.5 * std::cos(1.4), 0.5 * std::sin(1.4), 0}}, 2.0)},
      "a bend sharper than the tube");
  std::vector<DeviceTube> many;
  for (int k = 0; k < 9; ++k) {
    many.push_back(tube({{0, 0, double(k)}, {1, 0, double(k)}}, 0.9));
    many.back().density_g_cm3 = 1.0 + k;
  }
  expect_refused(many, "at most 8 materials");
}

}  // namespace
}  // namespace fluoro
