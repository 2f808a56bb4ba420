// The recorder (session/recorder.h) in process: runs split by take, frames kept in frame order
// whatever order the encoders finish them in, DSA masks mapped to the run's frames, and the
// shared budget: the session's oldest finished run goes first, then the run stops growing.
#include <gtest/gtest.h>

#include "session/recorder.h"

namespace fluoro::server {
namespace {

struct Frames {
  sim::SessionState s;
  Projection projection = Projection::from(CArmPose{}, Detector{80, 60, 8, 6}, glm::dvec3(0));
  Image p{8, 6};
  Frames() {
    s.detector = Detector{80, 60, 8, 6};
    s.record = true;
    s.take = 1;
    for (std::size_t k = 0; k < p.px.size(); ++k) p.px[k] = 0.1 * double(k);
  }
  void add(Recorder& r, std::uint64_t number, double primary = 0, bool mask = false,
           double kerma = 0) {
    s.pose.primary_deg = primary;
    Recorder::FrameIn in;
    in.number = number;
    in.captured = std::chrono::system_clock::time_point(std::chrono::milliseconds(50 * number));
    in.s = &s;
    in.projection = &projection;
    in.native = &p;
    in.mask = mask;
    in.air_kerma_mgy = kerma;
    in.pulse_kerma_mgy = 0.5;
    r.add(in);
  }
};

constexpr std::int64_t kFrameBytes = 8 * 6 * 2;

// Whose runs: the CT's patient only when the operator allows it and its tags pass; the runs
// of one recorder share a study that is not the CT's.
TEST(Recorder, RunsCarryThePatientOnlyWhenAllowedAndItsTagsPass) {
  const PatientTags ct{"Pancreas-CT-CB_001", "Pancreas-CT-CB_001", "", "M"};
  EXPECT_FALSE(sim::run_identity(ct, false));
  EXPECT_FALSE(sim::run_identity(PatientTags{}, true));
  std::string refused;
  EXPECT_FALSE(sim::run_identity({"M\xfcller", "7", "", ""}, true, &refused));
  EXPECT_EQ(refused, "PatientName (0010,0010) holds a byte that is not printable ASCII");
  const auto id = sim::run_identity(ct, true);
  ASSERT_TRUE(id);
  Recorder r(std::make_shared<RecordingBudget>(1 << 20), *id);
  Frames f;
  f.add(r, 1);
  f.s.take = 2;
  f.add(r, 2);
  const auto one = r.run(1), two = r.run(2);
  ASSERT_TRUE(one && two);
  EXPECT_EQ(one->identity.patient_name, "Pancreas-CT-CB_001");
  EXPECT_EQ(one->identity.sex, "M");
  EXPECT_FALSE(one->identity.study_uid.empty());
  EXPECT_EQ(one->identity.study_uid, two->identity.study_uid);
  Recorder anonymous(std::make_shared<RecordingBudget>(1 << 20));
  f.add(anonymous, 1);
  EXPECT_EQ(anonymous.run(1)->identity.patient_name, "TRAINING^PATIENT");
  EXPECT_NE(anonymous.run(1)->identity.study_uid, one->identity.study_uid);
}

TEST(Recorder, FramesKeepTheirOrderAndRunsSplitByTake) {
  auto budget = std::make_shared<RecordingBudget>(1 << 20);
  Recorder r(budget);
  Frames f;
  f.add(r, 1, 0, false, 1.0);
  f.add(r, 3, 10, false, 2.0);
  f.add(r, 2, 5, false, 1.5);  // finished after 3 by another encoder thread
  auto run = r.run(1);
  ASSERT_TRUE(run);
  ASSERT_EQ(run->frames.size(), 3u);
  EXPECT_EQ(run->frames[0].primary_deg, 0);
  EXPECT_EQ(run->frames[1].primary_deg, 5);
  EXPECT_EQ(run->frames[2].primary_deg, 10);
  EXPECT_DOUBLE_EQ(run->frames[1].time_ms, 50);
  EXPECT_DOUBLE_EQ(run->air_kerma_mgy, 2.0 - (1.0 - 0.5));  // from before the first pulse
  // The automatic window of the first frame (p from 0 to its 99.5th percentile); pixel 0 is
  // air: white in the fluoroscopy look.
  EXPECT_EQ((*run->frames[0].pixels)[0], 65535);
  EXPECT_GT(run->window_hi, run->window_lo);
  f.s.take = 2;
  f.add(r, 4);
  f.s.take = 1;
  f.add(r, 5);  // late, of a run already closed: dropped
  const auto list = r.list();
  ASSERT_EQ(list.size(), 2u);
  EXPECT_EQ(list[0].frames, 3);
  EXPECT_EQ(list[1].run, 2);
  EXPECT_EQ(list[1].frames, 1);
  EXPECT_EQ(budget->used.load(), 4 * kFrameBytes);
  EXPECT_FALSE(r.run(3));
}

TEST(Recorder, DsaMasksNameTheRunsFrames) {
  Recorder r(std::make_shared<RecordingBudget>(1 << 20));
  Frames f;
  f.s.subtraction = protocol::Subtraction::dsa;
  f.add(r, 10);  // before the first full-quality frame: no mask yet
  f.add(r, 11, 0, true);
  f.add(r, 12);
  f.add(r, 13, 0, true);  // the C-arm moved: a new mask
  f.add(r, 14);
  const auto run = r.run(1);
  ASSERT_TRUE(run);
  ASSERT_EQ(run->masks.size(), 2u);
  EXPECT_EQ(run->masks[0].mask, 2);
  EXPECT_EQ(run->masks[0].first, 2);
  EXPECT_EQ(run->masks[0].last, 3);
  EXPECT_EQ(run->masks[1].mask, 4);
  EXPECT_EQ(run->masks[1].last, 5);
  EXPECT_EQ(r.list()[0].subtraction, protocol::Subtraction::dsa);
}

TEST(Recorder, TheBudgetDropsOldFinishedRunsThenTruncates) {
  auto budget = std::make_shared<RecordingBudget>(3 * kFrameBytes);
  {
    Recorder r(budget);
    Frames f;
    f.add(r, 1);
    f.add(r, 2);
    f.s.take = 2;
    f.add(r, 3);
    f.add(r, 4);  // run 1 goes to make room
    auto list = r.list();
    ASSERT_EQ(list.size(), 1u);
    EXPECT_EQ(list[0].run, 2);
    EXPECT_EQ(list[0].frames, 2);
    // The session's record still has run 1, as it was, its frames gone.
    const auto history = r.history();
    ASSERT_EQ(history.size(), 2u);
    EXPECT_EQ(history[0].run, 1);
    EXPECT_EQ(history[0].frames, 2);
    EXPECT_FALSE(history[0].stored);
    EXPECT_EQ(history[0].bytes, 0);
    EXPECT_TRUE(history[1].stored);
    f.add(r, 5);
    f.add(r, 6);  // nothing left to drop: the run stops growing
    list = r.list();
    EXPECT_EQ(list[0].frames, 3);
    EXPECT_TRUE(list[0].truncated);
    EXPECT_EQ(budget->used.load(), 3 * kFrameBytes);
  }
  EXPECT_EQ(budget->used.load(), 0);  // an ended session gives its bytes back
}

TEST(Recorder, AtMostSixteenRunsASession) {
  auto budget = std::make_shared<RecordingBudget>(1 << 20);
  Recorder r(budget);
  Frames f;
  for (int k = 1; k <= 20; ++k) {
    f.s.take = std::uint64_t(k);
    f.add(r, std::uint64_t(k));
  }
  const auto list = r.list();
  ASSERT_EQ(list.size(), Recorder::kMaxRuns);
  EXPECT_EQ(list.front().run, 5);
  const auto history = r.history();
  ASSERT_EQ(history.size(), 20u);
  for (int k = 0; k < 20; ++k) {
    EXPECT_EQ(history[k].run, k + 1);
    EXPECT_EQ(history[k].stored, k >= 4);
  }
  EXPECT_EQ(budget->used.load(), std::int64_t(Recorder::kMaxRuns) * kFrameBytes);
}

}  // namespace
}  // namespace fluoro::server
