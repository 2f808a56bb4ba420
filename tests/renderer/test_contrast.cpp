// The contrast bolus on the phantom's vessel tree: it reaches a point at distance / speed, a
// vessel near the injection site fills before one downstream, and concentration returns to
// zero after wash-out. Bad injections are refused naming the field.
#include <gtest/gtest.h>

#include <cmath>

#include "fluoro/renderer/contrast.h"
#include "fluoro/renderer/phantom.h"

namespace fluoro {
namespace {

struct Vessels {
  VesselMap map;
  Vessels() {
    map.grid = Phantom::grid({128, 128, 118}, glm::dvec3(0.0));
    map.label = Phantom::thorax().voxelize_labels(map.grid);
  }
  std::size_t voxel(glm::dvec3 lps) const {
    const glm::dvec3 f = map.grid.lps_to_index(lps);
    const glm::ivec3 n = map.grid.dims;
    return (std::size_t(std::lround(f.z)) * n.y + std::size_t(std::lround(f.y))) * n.x +
           std::size_t(std::lround(f.x));
  }
};

// The descending aorta runs straight from (20, 45, 90) to (20, 45, -140) mm (label 3).
const glm::dvec3 kTip{20, 45, 80};

TEST(Contrast, TheBolusArrivesAtDistanceOverSpeed) {
  const Vessels v;
  BolusModel m;
  m.flow_speed_mm_s = 200;
  ContrastInjection inj;
  inj.tip_lps = kTip;
  inj.start_s = 1.0;
  const Bolus b(v.map, inj, m);
  for (double down : {50.0, 100.0, 180.0}) {
    const std::size_t x = v.voxel(kTip - glm::dvec3(0, 0, down));
    const double predicted = inj.start_s + down / m.flow_speed_mm_s;
    std::printf("%.0f mm downstream: geodesic %.1f mm, arrival %.3f s (straight line %.3f s)\n",
                down, b.distance_mm()[x], b.arrival_s(x), predicted);
    // Within a voxel (2.8 mm) of the straight-line distance along this straight vessel.
    EXPECT_NEAR(b.distance_mm()[x], down, 3.0);
    EXPECT_EQ(b.concentration(x, b.arrival_s(x) - 0.005), 0.0);
    EXPECT_GT(b.concentration(x, b.arrival_s(x) + 0.05), 0.0);
  }
}

// The blood flow the contrast mixes into is the vessel's (issue 15, item 5). Resting adult
// means: the cardiac output is 5 L/min, 83 ml/s (Guyton and Hall, Textbook of Medical
// Physiology, 13th ed., 2016, ch. 20), the ascending aorta carrying it less ~4 % to the coronary
// arteries; a common carotid 6.0 +- 1.3 ml/s (Holdsworth et al., Physiol. Meas. 20 (1999) 219,
// 17 volunteers); the kidneys 1.1 L/min together, 22 % of the output (Guyton and Hall, ch. 27),
// 9 ml/s a renal artery. So 15 ml/s of 300 mgI/ml into the descending aorta (60 ml/s) peaks at
// 60 mgI/ml, and 5 ml/s into a renal artery at 107 mgI/ml: with the old fixed 20 ml/s they read
// 129 (x2.1) and 60 (x0.56).
TEST(Contrast, TheBolusMixesIntoItsVesselsOwnFlow) {
  EXPECT_DOUBLE_EQ(resting_blood_flow_ml_s("aorta_ascending"), 80.0);
  EXPECT_DOUBLE_EQ(resting_blood_flow_ml_s("aorta_descending"), 60.0);
  EXPECT_DOUBLE_EQ(resting_blood_flow_ml_s("carotid_left"), 6.0);
  EXPECT_DOUBLE_EQ(resting_blood_flow_ml_s("renal_left"), 9.0);
  EXPECT_DOUBLE_EQ(resting_blood_flow_ml_s("renal_right"), 9.0);
  EXPECT_EQ(resting_blood_flow_ml_s("portal_vein"), 0.0);  // not in the table
  // Every label of the phantom has a flow, and the aorta's branches add up: what leaves the
  // ascending aorta reaches the descending one or its three arch branches.
  const Phantom phantom = Phantom::thorax();
  for (const Shape& sh : phantom.shapes()) {
    if (sh.label > 0) {
      EXPECT_GT(resting_blood_flow_ml_s(sh.name), 0.0) << sh.name;
    }
  }
  EXPECT_DOUBLE_EQ(
      resting_blood_flow_ml_s("aorta_ascending"),
      resting_blood_flow_ml_s("aorta_descending") + resting_blood_flow_ml_s("brachiocephalic") +
          resting_blood_flow_ml_s("carotid_left") + resting_blood_flow_ml_s("subclavian_left"));
  ContrastInjection aorta;
  aorta.rate_ml_s = 15;
  EXPECT_NEAR(diluted_mg_ml(aorta, resting_blood_flow_ml_s("aorta_descending")), 60.0, 1e-12);
  ContrastInjection renal;
  renal.rate_ml_s = 5;
  EXPECT_NEAR(diluted_mg_ml(renal, resting_blood_flow_ml_s("renal_left")), 107.14, 0.01);
  // The bolus peaks there.
  const Vessels v;
  aorta.tip_lps = kTip;
  BolusModel m;
  m.blood_flow_ml_s = 60;
  const Bolus b(v.map, aorta, m);
  EXPECT_NEAR(b.peak_mg_ml(), 60.0, 1e-12);
  EXPECT_NEAR(b.concentration(v.voxel(kTip), b.tau_peak_s()), 60.0, 1e-9);
}

TEST(Contrast, NearVesselsFillBeforeFarOnesAndWashOut) {
  const Vessels v;
  ContrastInjection inj;
  inj.tip_lps = kTip;
  inj.rate_ml_s = 5;
  inj.duration_s = 2;
  const Bolus b(v.map, inj);
  const std::size_t near = v.voxel(kTip - glm::dvec3(0, 0, 40));
  const std::size_t renal = v.voxel({50, 50, -83});   // the left renal artery, off the aorta
  const std::size_t iliac = v.voxel({50, 35, -154});  // the left iliac, further down
  ASSERT_TRUE(std::isfinite(b.arrival_s(renal)) && std::isfinite(b.arrival_s(iliac)))
      << "both lie in vessels";
  std::printf("arrival: aorta 40 mm down %.3f s, left renal %.3f s, left iliac %.3f s\n",
              b.arrival_s(near), b.arrival_s(renal), b.arrival_s(iliac));
  EXPECT_LT(b.arrival_s(near), b.arrival_s(renal));
  EXPECT_LT(b.arrival_s(renal), b.arrival_s(iliac));
  // The peak: the syringe's concentration diluted by the blood flow, at half the duration.
  const double peak = 300.0 * 5 / (5 + 20);
  EXPECT_NEAR(b.concentration(near, b.arrival_s(near) + 1.0), peak, 1e-9);
  // Wash-out: back under 1e-3 of the peak, and to zero as time goes on.
  const double out = b.arrival_s(iliac) + b.washout_s();
  EXPECT_LT(b.concentration(iliac, out), 1e-3 * peak);
  EXPECT_LT(b.concentration(iliac, out + 30), 1e-9);
  // Outside the vessels nothing fills.
  EXPECT_EQ(b.concentration(v.voxel({0, 0, 0}), 5.0), 0.0);
  EXPECT_FALSE(std::isfinite(b.distance_mm()[v.voxel({0, 0, 0})]));
}

TEST(Contrast, BadInjectionsNameTheField) {
  const Vessels v;
  auto field = [&](ContrastInjection inj, BolusModel m = {}) -> std::string {
    try {
      Bolus b(v.map, inj, m);
    } catch (const std::invalid_argument& e) {
      const std::string w = e.what();
      return w.substr(0, w.find(':') == std::string::npos ? w.find(' ') : w.find(':'));
    }
    return "<accepted>";
  };
  ContrastInjection ok;
  ok.tip_lps = kTip;
  EXPECT_EQ(field(ok), "<accepted>");
  ContrastInjection bad = ok;
  bad.tip_lps = {0, 0, 0};  // the heart's centre: no vessel label there
  EXPECT_EQ(field(bad), "tip");
  bad.tip_lps = {900, 0, 0};
  EXPECT_EQ(field(bad), "tip");
  bad = ok;
  bad.rate_ml_s = -1;
  EXPECT_EQ(field(bad), "rate_ml_s");
  bad = ok;
  bad.duration_s = 600;
  EXPECT_EQ(field(bad), "duration_s");
  bad = ok;
  bad.concentration_mg_ml = NAN;
  EXPECT_EQ(field(bad), "concentration_mg_ml");
  BolusModel m;
  m.flow_speed_mm_s = 0;
  EXPECT_EQ(field(ok, m), "flow_speed_mm_s");
  VesselMap wrong = v.map;
  wrong.label.resize(10);
  EXPECT_THROW(Bolus(wrong, ok), std::invalid_argument);
}

TEST(Contrast, VesselsGrownFromASeedInAContrastEnhancedCtMatchTheLabels) {
  // A contrast-enhanced CT of the phantom: +300 HU in the lumen.
  const Vessels v;
  Volume ct = Phantom::thorax().voxelize(v.map.grid);
  for (std::size_t k = 0; k < ct.hu.size(); ++k)
    if (v.map.label[k]) ct.hu[k] = std::int16_t(ct.hu[k] + 300);
  const VesselMap grown = grow_vessels(ct, kTip, 250, 450);
  std::size_t both = 0, a = 0, b = 0;
  for (std::size_t k = 0; k < grown.label.size(); ++k) {
    a += grown.label[k] != 0;
    b += v.map.label[k] != 0;
    both += grown.label[k] && v.map.label[k];
  }
  const double dice = 2.0 * double(both) / double(a + b);
  std::printf("grown %zu voxels, labelled %zu, Dice %.3f\n", a, b, dice);
  EXPECT_GT(dice, 0.9);
  // The bolus runs through the grown tree as through the labels.
  ContrastInjection inj;
  inj.tip_lps = kTip;
  const Bolus from_grown(grown, inj), from_labels(v.map, inj);
  const std::size_t x = v.voxel({50, 50, -83});  // the left renal artery
  EXPECT_NEAR(from_grown.distance_mm()[x], from_labels.distance_mm()[x], 6.0);
  auto field = [&](glm::dvec3 seed, double lo, double hi, std::size_t max) -> std::string {
    try {
      grow_vessels(ct, seed, lo, hi, max);
    } catch (const std::invalid_argument& e) {
      const std::string w = e.what();
      return w.substr(0, w.find(':'));
    }
    return "<accepted>";
  };
  EXPECT_EQ(field(kTip, -100, 450, 200000), "hu_min") << "a window that takes in the tissue leaks";
  EXPECT_EQ(field({0, 0, 0}, 250, 450, 200000), "seed_mm") << "the heart's centre is no vessel";
  EXPECT_EQ(field({900, 0, 0}, 250, 450, 200000), "seed_mm");
  EXPECT_EQ(field(kTip, 450, 250, 200000), "hu_max");
}

}  // namespace
}  // namespace fluoro
