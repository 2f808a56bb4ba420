// H.264 frames without a daemon: the session's encoder (sim/video.h) against the clients'
// decoder (protocol/video.h) on pictures built in code.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <vector>

#include "fluoro/protocol/video.h"
#include "fluoro/sim/video.h"

namespace fluoro::sim {
namespace {

// A radiograph-like picture: a smooth field, a dark disc (a vessel's cross-section) and a
// bright bar, moved by `shift` pixels.
std::vector<std::uint8_t> picture(int w, int h, double shift) {
  std::vector<std::uint8_t> g(std::size_t(w) * h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double v = 90 + 60 * std::sin((x + shift) * 0.05) * std::cos(y * 0.04);
      const double dx = x - w / 2.0 - shift, dy = y - h / 2.0;
      if (dx * dx + dy * dy < 0.04 * w * h) v -= 50;
      if (std::abs(y - h / 3.0) < 3) v += 70;
      g[std::size_t(y) * w + x] = std::uint8_t(std::clamp(std::lround(v), 0L, 255L));
    }
  return g;
}

double psnr(const std::vector<std::uint8_t>& a, const std::vector<std::uint8_t>& b) {
  double se = 0;
  for (std::size_t k = 0; k < a.size(); ++k) se += (double(a[k]) - b[k]) * (double(a[k]) - b[k]);
  return 10 * std::log10(255.0 * 255.0 / (se / double(a.size())));
}

bool starts_with_sps(const std::vector<std::uint8_t>& au) {
  // Annex B: a start code, then NAL units; an IDR's access unit carries SPS (type 7) first
  // (after any access unit delimiter or SEI).
  for (std::size_t k = 0; k + 4 < au.size(); ++k)
    if (au[k] == 0 && au[k + 1] == 0 && au[k + 2] == 1) return (au[k + 3] & 0x1F) == 7;
  return false;
}

TEST(Video, EachPictureIsOneAccessUnitThatDecodesToItself) {
  VideoOptions o;
  o.width = 160;
  o.height = 120;
  H264Encoder enc(o);
  protocol::H264Decoder dec;
  for (int k = 0; k < 20; ++k) {
    const auto src = picture(o.width, o.height, 0.7 * k);
    const H264Encoder::Unit u = enc.encode(src.data(), false);
    ASSERT_FALSE(u.bytes.empty());
    EXPECT_EQ(u.key, k == 0) << "picture " << k;
    if (k == 0) {
      EXPECT_TRUE(starts_with_sps(u.bytes));
    }
    const auto pic = dec.decode(u.bytes.data(), u.bytes.size(), o.width, o.height);
    ASSERT_TRUE(pic) << "picture " << k << " held back: the stream must have no delay";
    ASSERT_EQ(pic->grey.size(), src.size());
    EXPECT_GT(psnr(src, pic->grey), 38.0) << "picture " << k;
  }
  EXPECT_EQ(enc.pictures(), 20u);
}

TEST(Video, AForcedKeyFrameIsAnIdrADecoderCanStartFrom) {
  VideoOptions o;
  o.width = o.height = 96;
  H264Encoder enc(o);
  std::vector<H264Encoder::Unit> units;
  for (int k = 0; k < 12; ++k) units.push_back(enc.encode(picture(96, 96, k).data(), k == 7));
  EXPECT_TRUE(units[7].key);
  EXPECT_TRUE(starts_with_sps(units[7].bytes));
  for (int k = 1; k < 12; ++k)
    if (k != 7) {
      EXPECT_FALSE(units[k].key) << k;
    }
  // A viewer that joins at the IDR decodes from there on.
  protocol::H264Decoder late;
  for (int k = 7; k < 12; ++k) {
    const auto pic = late.decode(units[k].bytes.data(), units[k].bytes.size(), 96, 96);
    ASSERT_TRUE(pic) << k;
    EXPECT_GT(psnr(picture(96, 96, k), pic->grey), 38.0) << k;
  }
}

TEST(Video, OddSizesArePaddedAndCroppedBack) {
  VideoOptions o;
  o.width = 95;
  o.height = 63;
  H264Encoder enc(o);
  protocol::H264Decoder dec;
  const auto src = picture(95, 63, 0);
  const auto u = enc.encode(src.data(), true);
  const auto pic = dec.decode(u.bytes.data(), u.bytes.size(), 95, 63);
  ASSERT_TRUE(pic);
  EXPECT_EQ(pic->width, 95);
  EXPECT_EQ(pic->height, 63);
  EXPECT_GT(psnr(src, pic->grey), 38.0);
  // A header that claims a larger picture than the stream holds is refused, naming both.
  const auto next = enc.encode(src.data(), false);
  try {
    dec.decode(next.bytes.data(), next.bytes.size(), 200, 63);
    ADD_FAILURE() << "a 96 x 64 picture was taken for a 200 x 63 frame";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("200 x 63"), std::string::npos) << e.what();
  }
}

TEST(Video, TheCeilingHoldsEveryPictureToOneFramesShare) {
  VideoOptions o;
  o.width = o.height = 256;
  o.max_kbps = 600;  // 2.5 kB a frame at 30 fps
  o.crf = 1;         // asks for everything: the ceiling alone decides
  H264Encoder enc(o);
  std::vector<std::uint8_t> noise(256 * 256);
  std::uint32_t x = 1;
  double total = 0;
  for (int k = 0; k < 30; ++k) {
    for (auto& v : noise) v = std::uint8_t((x = x * 1664525u + 1013904223u) >> 24);
    const auto u = enc.encode(noise.data(), false);
    total += double(u.bytes.size());
    if (k > 0) {
      EXPECT_LT(u.bytes.size(), 2 * 2500u) << "picture " << k;
    }
  }
  EXPECT_LT(total * 8 / 1000, 1.2 * 600) << "kbit over a second (30 frames) of pure noise";
  EXPECT_EQ(video_max_kbps(o), 600);
  o.max_kbps = 0;
  o.width = o.height = 512;
  EXPECT_EQ(video_max_kbps(o), 1049);  // 4 Mbit/s per megapixel at 30 fps
  o.width = o.height = 64;
  EXPECT_EQ(video_max_kbps(o), kMinAutoKbps);
  // Grain: twice the area's ceiling nearly and a lower CRF; an explicit CRF is kept, within 1..51.
  o.width = o.height = 512;
  o.crf = 0;
  EXPECT_EQ(video_crf(o), kDefaultCrf);
  o.grain = true;
  EXPECT_EQ(video_max_kbps(o), 1992);  // 7.6 Mbit/s per megapixel
  EXPECT_EQ(video_crf(o), kGrainCrf);
  o.crf = 60;
  EXPECT_EQ(video_crf(o), 51);
}

TEST(Video, GarbageBytesAreRefusedOrIgnoredNeverACrash) {
  protocol::H264Decoder dec;
  std::vector<std::uint8_t> junk(5000);
  std::uint32_t x = 7;
  for (auto& v : junk) v = std::uint8_t((x = x * 1103515245u + 12345u) >> 16);
  for (int k = 0; k < 5; ++k) {
    try {
      const auto pic = dec.decode(junk.data(), junk.size(), 64, 64);
      EXPECT_FALSE(pic && pic->grey.size() != 64u * 64u);
    } catch (const std::runtime_error&) {
    }
  }
  EXPECT_THROW(dec.decode(junk.data(), 0, 64, 64), std::runtime_error);
  // It still decodes a real stream afterwards, from its IDR.
  VideoOptions o;
  o.width = o.height = 64;
  H264Encoder enc(o);
  const auto u = enc.encode(picture(64, 64, 0).data(), true);
  std::optional<protocol::Picture> pic;
  for (int k = 0; k < 2 && !pic; ++k) pic = dec.decode(u.bytes.data(), u.bytes.size(), 64, 64);
  ASSERT_TRUE(pic);
  EXPECT_GT(psnr(picture(64, 64, 0), pic->grey), 38.0);
}

TEST(Video, ImpossibleSizesAreRefusedNamingThem) {
  VideoOptions o;
  o.width = 0;
  o.height = 64;
  try {
    H264Encoder enc(o);
    ADD_FAILURE();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("0 x 64"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace fluoro::sim
