// A session's subscribers (server/src/session/viewers.h): the connection cap, what the frames
// must carry, frames in order (a late one dropped), events to all, the end, and how long no
// one has watched. The subscribers are plain implementations of the interface that record
// what they are given.
#include <gtest/gtest.h>

#include <mutex>

#include "session/viewers.h"

namespace fluoro::server {
namespace {

struct Recorded : Subscriber {
  bool message = true, jpeg = false;
  std::vector<std::uint64_t> frames;
  std::vector<std::string> events, ends;
  void frame(std::shared_ptr<const EncodedFrame> f) override { frames.push_back(f->number); }
  void event(std::string json) override { events.push_back(std::move(json)); }
  void end(std::string reason) override { ends.push_back(std::move(reason)); }
  bool wants_message() const override { return message; }
  bool wants_jpeg() const override { return jpeg; }
};

std::shared_ptr<EncodedFrame> frame(std::uint64_t n) {
  auto f = std::make_shared<EncodedFrame>();
  f->number = n;
  return f;
}

TEST(Viewers, AtMostTheCapJoinAndTheWantsAreTheirs) {
  Viewers v(2);
  auto a = std::make_shared<Recorded>(), b = std::make_shared<Recorded>();
  auto c = std::make_shared<Recorded>();
  EXPECT_FALSE(v.wants().any()) << "no one watches: nothing to carry";
  EXPECT_EQ(v.join(a), Viewers::Join::ok);
  b->message = false;
  b->jpeg = true;  // an MJPEG viewer
  EXPECT_EQ(v.join(b), Viewers::Join::ok);
  EXPECT_EQ(v.join(c), Viewers::Join::full);
  EXPECT_EQ(v.count(), 2);
  EXPECT_TRUE(v.wants().message);
  EXPECT_TRUE(v.wants().jpeg);
  v.leave(b.get());
  EXPECT_FALSE(v.wants().jpeg);
  EXPECT_EQ(v.join(c), Viewers::Join::ok);
  // A subscriber that is gone (its connection freed) no longer counts.
  c.reset();
  EXPECT_EQ(v.count(), 1);
}

TEST(Viewers, FramesGoOutInOrderEventsToAllAndTheEndOnce) {
  Viewers v(8);
  auto a = std::make_shared<Recorded>(), b = std::make_shared<Recorded>();
  v.join(a);
  v.join(b);
  EXPECT_TRUE(v.deliver(frame(1)));
  EXPECT_TRUE(v.deliver(frame(3)));
  EXPECT_FALSE(v.deliver(frame(2))) << "a later frame went out already: two encoders raced";
  EXPECT_EQ(a->frames, (std::vector<std::uint64_t>{1, 3}));
  EXPECT_EQ(b->frames, a->frames);
  v.tell(R"({"type":"injection"})");
  EXPECT_EQ(a->events.size(), 1u);
  EXPECT_EQ(b->events.size(), 1u);
  EXPECT_TRUE(v.close("the session was deleted"));
  EXPECT_FALSE(v.close("again")) << "closed once";
  EXPECT_EQ(a->ends, (std::vector<std::string>{"the session was deleted"}));
  EXPECT_FALSE(v.deliver(frame(4))) << "closed: nothing goes out";
  EXPECT_EQ(v.join(std::make_shared<Recorded>()), Viewers::Join::ended);
}

TEST(Viewers, IdleOnlyWhileNoOneWatches) {
  Viewers v(8);
  const auto t0 = Viewers::Clock::now();
  EXPECT_GE(v.idle_s(t0 + std::chrono::seconds(5)), 4.9) << "no one yet: idle since creation";
  auto a = std::make_shared<Recorded>();
  v.join(a);
  EXPECT_EQ(v.idle_s(Viewers::Clock::now() + std::chrono::seconds(60)), 0.0);
  v.leave(a.get());
  const auto left = Viewers::Clock::now();
  EXPECT_NEAR(v.idle_s(left + std::chrono::seconds(30)), 30.0, 0.5);
}

}  // namespace
}  // namespace fluoro::server
