// The geometry contract (docs/GEOMETRY.md): axes, projection matrix, and a marker that lands
// on the pixel its projection predicts in a real GPU render, for AP, LAO 90, RAO 30 / CAU 20
// and CRA 40; the image is not mirrored.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "fluoro/renderer/phantom.h"
#include "support/renderer.h"

namespace fluoro {
namespace {

void expect_vec(glm::dvec3 a, glm::dvec3 b, const char* what) {
  EXPECT_NEAR(glm::length(a - b), 0.0, 1e-12) << what;
}

TEST(Geometry, ApViewAxes) {
  const Projection p = test::projection(0, 0, 100, {0, 0, 0});
  expect_vec(p.d, {0, -1, 0}, "beam from posterior (tube under the table) to anterior");
  expect_vec(p.u, {1, 0, 0}, "columns run to the patient's left");
  expect_vec(p.v, {0, 0, -1}, "rows run to the feet: head at the top");
  expect_vec(p.source, {0, 750, 0}, "source SOD behind the isocentre");
  expect_vec(p.detector_centre, {0, -350, 0}, "detector SID - SOD in front");
}

TEST(Geometry, Lao90PutsTheDetectorOnThePatientsLeft) {
  const Projection p = test::projection(90, 0, 100, {0, 0, 0});
  EXPECT_GT(p.detector_centre.x, 300.0);
  EXPECT_LT(p.source.x, -700.0);
}

TEST(Geometry, TableShiftMovesTheIsocentre) {
  CArmPose pose;
  pose.table_mm = {10, 0, -20};
  const Projection p = Projection::from(pose, Detector{}, {0, 0, 0});
  expect_vec(p.source, glm::dvec3(-10, 750, 20),
             "patient moved +t: isocentre at -t in the patient");
}

TEST(Geometry, MatrixAgreesWithPixelCentres) {
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> ang(-180, 180), sec(-90, 90), t(0.05, 0.99);
  for (int n = 0; n < 50; ++n) {
    CArmPose pose;
    pose.primary_deg = ang(rng);
    pose.secondary_deg = sec(rng);
    pose.isocenter = glm::dvec3(ang(rng), ang(rng), ang(rng));
    const Detector det{400, 300, 640, 480};
    const Projection p = Projection::from(pose, det, {0, 0, 0});
    const double i = 639 * t(rng), j = 479 * t(rng);
    const glm::dvec3 on_ray = p.source + t(rng) * (p.pixel_centre(i, j) - p.source);
    const glm::dvec2 q = p.project(on_ray);
    EXPECT_NEAR(q.x, i, 1e-6);
    EXPECT_NEAR(q.y, j, 1e-6);
  }
}

TEST(Geometry, RejectsBadNumbers) {
  for (double bad : {std::nan(""), double(INFINITY), -double(INFINITY)}) {
    CArmPose p;
    p.primary_deg = bad;
    EXPECT_THROW(validate(p), std::invalid_argument);
    p = {};
    p.sid_mm = bad;
    EXPECT_THROW(validate(p), std::invalid_argument);
    p = {};
    p.isocenter = glm::dvec3(0, bad, 0);
    EXPECT_THROW(validate(p), std::invalid_argument);
  }
  CArmPose p;
  p.sod_mm = -10;
  EXPECT_THROW(validate(p), std::invalid_argument);
  p = {};
  p.sod_mm = 1200;  // beyond the detector
  EXPECT_THROW(validate(p), std::invalid_argument);
  p = {};
  p.primary_deg = 180.5;
  EXPECT_THROW(validate(p), std::invalid_argument);
  EXPECT_THROW(validate(Detector{-300, 300, 10, 10}), std::invalid_argument);
  EXPECT_THROW(validate(Detector{300, 300, 0, 10}), std::invalid_argument);
  try {
    CArmPose q;
    q.secondary_deg = std::nan("");
    validate(q);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("secondary-angle"), std::string::npos) << e.what();
  }
}

// Centroid of what the marker adds to the image, in pixel coordinates.
glm::dvec2 marker_centroid(int with, int without, const Projection& p) {
  RenderSettings s;
  const Image a = test::renderer().render(with, p, s).line_integral;
  const Image b = test::renderer().render(without, p, s).line_integral;
  double w = 0, x = 0, y = 0;
  for (int j = 0; j < a.rows; ++j)
    for (int i = 0; i < a.cols; ++i) {
      const double d = std::max(0.0, a.at(i, j) - b.at(i, j));
      w += d;
      x += d * i;
      y += d * j;
    }
  EXPECT_GT(w, 0.0);
  return {x / w, y / w};
}

TEST(Geometry, MarkerLandsWherePredicted) {
  Phantom body, marked;
  body.add(cylinder("body", {0, 0, -100}, {0, 0, 100}, 110, 80, 1040));
  marked = body;
  const glm::dvec3 marker{45, -20, 35};  // patient left, anterior, superior
  marked.add(ellipsoid("marker", marker, {4, 4, 4}, 3000));
  const VolumeGrid g = Phantom::grid({128, 96, 100}, {2, 2, 2});
  const int with = test::renderer().add_volume(std::make_shared<Volume>(marked.voxelize(g)));
  const int without = test::renderer().add_volume(std::make_shared<Volume>(body.voxelize(g)));
  struct Pose {
    const char* name;
    double a, b;
  };
  for (Pose pose : {Pose{"AP", 0, 0}, Pose{"LAO 90", 90, 0}, Pose{"RAO 30 / CAU 20", -30, -20},
                    Pose{"CRA 40", 0, 40}}) {
    const Projection p = test::projection(pose.a, pose.b, 128, {0, 0, 0}, 1100, 750, 300);
    const glm::dvec2 want = p.project(marker);
    const glm::dvec2 got = marker_centroid(with, without, p);
    std::printf("  %-16s predicted (%.2f, %.2f)  rendered (%.2f, %.2f)\n", pose.name, want.x,
                want.y, got.x, got.y);
    EXPECT_NEAR(got.x, want.x, 0.25) << pose.name;
    EXPECT_NEAR(got.y, want.y, 0.25) << pose.name;
    if (pose.a == 0 && pose.b == 0) {
      EXPECT_GT(got.x, 64.0 + 10) << "AP: the patient's left is on the image's right";
      EXPECT_LT(got.y, 64.0 - 10) << "AP: superior is at the top";
    }
  }
  test::renderer().remove_volume(with);
  test::renderer().remove_volume(without);
}

}  // namespace
}  // namespace fluoro
