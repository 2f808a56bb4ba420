// The newest-frame slot both stream connections keep (session_stream.h): a newer frame replaces
// a stale unsent one, an older one is never sent after a newer, and every frame not sent is
// reported dropped, once.
#include <gtest/gtest.h>

#include "session_stream.h"

namespace fluoro::server {
namespace {

std::shared_ptr<const EncodedFrame> frame(std::uint64_t number) {
  auto f = std::make_shared<EncodedFrame>();
  f->number = number;
  return f;
}

TEST(LatestFrame, TheNewestReplacesAStaleUnsentFrame) {
  LatestFrame slot;
  EXPECT_EQ(slot.take(), nullptr);
  EXPECT_FALSE(slot.offer(frame(1)));
  EXPECT_EQ(slot.take()->number, 1u);
  EXPECT_EQ(slot.take(), nullptr);  // taken: the slot is empty
  EXPECT_FALSE(slot.offer(frame(2)));
  EXPECT_TRUE(slot.offer(frame(4)));  // 2 was never sent: dropped for 4
  EXPECT_EQ(slot.take()->number, 4u);
}

// Two encoder threads may hand over k + 1, then k: k is dropped, sent or not.
TEST(LatestFrame, AnOlderFrameNeverFollowsANewerOne) {
  LatestFrame slot;
  EXPECT_FALSE(slot.offer(frame(6)));
  EXPECT_TRUE(slot.offer(frame(5)));
  EXPECT_EQ(slot.take()->number, 6u);
  EXPECT_TRUE(slot.offer(frame(6)));  // already taken once
  EXPECT_EQ(slot.take(), nullptr);
  EXPECT_FALSE(slot.offer(frame(7)));
  slot.clear();  // the connection went away
  EXPECT_EQ(slot.take(), nullptr);
  EXPECT_TRUE(slot.offer(frame(7)));  // the order holds after a clear too
}

}  // namespace
}  // namespace fluoro::server
