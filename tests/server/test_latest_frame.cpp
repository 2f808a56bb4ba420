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
  EXPECT_FALSE(slot.offer(frame(1)).dropped);
  EXPECT_EQ(slot.take()->number, 1u);
  EXPECT_EQ(slot.take(), nullptr);  // taken: the slot is empty
  EXPECT_FALSE(slot.offer(frame(2)).behind);
  const LatestFrame::Offered r = slot.offer(frame(4));
  EXPECT_EQ(r.dropped, 1);  // 2 was never sent: dropped for 4
  EXPECT_TRUE(r.behind) << "the link is slower than the stream";
  EXPECT_EQ(slot.take()->number, 4u);
}

// Two encoder threads may hand over k + 1, then k: k is dropped, sent or not.
TEST(LatestFrame, AnOlderFrameNeverFollowsANewerOne) {
  LatestFrame slot;
  EXPECT_FALSE(slot.offer(frame(6)).dropped);
  const LatestFrame::Offered r = slot.offer(frame(5));
  EXPECT_EQ(r.dropped, 1);
  EXPECT_FALSE(r.behind) << "out of order says nothing of the link";
  EXPECT_EQ(slot.take()->number, 6u);
  EXPECT_TRUE(slot.offer(frame(6)).dropped);  // already taken once
  EXPECT_EQ(slot.take(), nullptr);
  EXPECT_FALSE(slot.offer(frame(7)).dropped);
  slot.clear();  // the connection went away
  EXPECT_EQ(slot.take(), nullptr);
  EXPECT_TRUE(slot.offer(frame(7)).dropped);  // the order holds after a clear too
}

std::shared_ptr<const EncodedFrame> video(std::uint64_t number, bool key) {
  auto f = std::make_shared<EncodedFrame>();
  f->number = number;
  f->video = true;
  f->key = key;
  return f;
}

// What a viewer's decoder is handed: the numbers taken from the slot, in order.
struct Viewer {
  LatestFrame slot;
  std::vector<std::uint64_t> sent;
  int dropped = 0, asked = 0;
  void offer(std::uint64_t n, bool key) {
    const auto r = slot.offer(video(n, key));
    dropped += r.dropped;
    asked += r.want_key;
  }
  void send() {
    if (auto f = slot.take()) sent.push_back(f->number);
  }
};

// h264: a stream starts at an IDR, and after a frame is lost it sends nothing until the next.
TEST(LatestFrame, AnH264StreamNeverSkipsAFrameItsDecoderNeeds) {
  Viewer v;
  v.offer(1, false);  // joined mid-stream: useless before an IDR
  v.send();
  EXPECT_TRUE(v.sent.empty());
  EXPECT_EQ(v.dropped, 1);
  v.offer(2, true);
  v.send();
  v.offer(3, false);
  v.send();
  v.offer(4, false);
  v.offer(5, false);  // 4 was never sent: 5 cannot be decoded without it
  EXPECT_EQ(v.asked, 1);
  v.send();
  v.offer(6, false);
  v.send();
  EXPECT_EQ(v.sent, (std::vector<std::uint64_t>{2, 3}));
  v.offer(7, true);  // the IDR asked for
  v.send();
  v.offer(8, false);
  v.send();
  EXPECT_EQ(v.sent, (std::vector<std::uint64_t>{2, 3, 7, 8}));
  EXPECT_EQ(v.asked, 1);
  EXPECT_EQ(v.dropped, 4);  // 1, 4, 5 and 6
}

// An IDR that replaces an unsent frame loses nothing: the decoder starts over from it.
TEST(LatestFrame, AnIdrReplacingAnUnsentFrameAsksForNothing) {
  Viewer v;
  v.offer(1, true);
  v.send();
  v.offer(2, false);
  v.offer(3, true);
  v.send();
  v.offer(4, false);
  v.send();
  EXPECT_EQ(v.sent, (std::vector<std::uint64_t>{1, 3, 4}));
  EXPECT_EQ(v.asked, 0);
  EXPECT_EQ(v.dropped, 1);
  // A stale IDR (an encoder thread behind) is lost like any frame: the next must be an IDR.
  v.offer(6, false);
  v.offer(5, true);  // 6 was encoded after 5 and needs it
  EXPECT_EQ(v.asked, 1);
  EXPECT_EQ(v.dropped, 3);
  v.send();
  EXPECT_EQ(v.sent, (std::vector<std::uint64_t>{1, 3, 4}));
}

}  // namespace
}  // namespace fluoro::server
