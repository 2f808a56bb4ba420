// h264 frames end to end (docs/PROTOCOL.md, "H.264 frames"): a real fluorod on loopback, its
// stream decoded by the clients' decoder (protocol/video.h) and compared with the raw16 image
// of the same spec; key frames for a viewer that joins, asks or falls behind.
#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "fluoro/protocol/video.h"
#include "support/daemon.h"

namespace fluoro::test {
namespace {

using protocol::FrameHeader;
using protocol::PixelFormat;

bool key(const protocol::ReceivedFrame& f) { return f.header.flags & FrameHeader::kKeyFrame; }

// The reference chain a decoder follows (ITU-T H.264 7.3.2.1.1 and 7.3.3): each access unit's
// frame_num, and whether it is a reference. A P picture after a reference picture has the next
// frame_num; a gap is a lost reference, which the decoder conceals and does not report.
// Frame numbers in the headers cannot say so: a frame that reached its encoder thread after its
// successor was never encoded, and its number is missing from every viewer's stream.
class SliceHeaders {
 public:
  struct Picture {
    bool idr = false, reference = false;
    bool after_sps = false;  // an SPS came before it (else frame_num is unknown)
    std::uint32_t frame_num = 0;
  };
  std::uint32_t max_frame_num() const { return max_frame_num_; }

  Picture read(const std::vector<std::uint8_t>& au) {
    Picture out;
    bool slice = false;
    for (const auto& nal : units(au)) {
      if (nal.empty()) continue;
      const int type = nal[0] & 0x1f;
      Bits b(nal);
      b.u(8);  // the NAL header
      if (type == 7) {
        sps(b);
      } else if ((type == 1 || type == 5) && !slice) {
        slice = true;
        out.after_sps = max_frame_num_ > 0;
        b.ue();  // first_mb_in_slice
        b.ue();  // slice_type
        b.ue();  // pic_parameter_set_id
        out.frame_num = b.u(log2_max_frame_num_);
        out.idr = type == 5;
        out.reference = (nal[0] & 0x60) != 0;
      }
    }
    EXPECT_TRUE(slice) << "an access unit without a slice";
    return out;
  }

 private:
  struct Bits {
    std::vector<std::uint8_t> rbsp;  // emulation prevention bytes removed
    std::size_t at = 0;
    explicit Bits(const std::vector<std::uint8_t>& nal) {
      int zeros = 0;
      for (std::uint8_t c : nal) {
        if (zeros >= 2 && c == 3) {
          zeros = 0;
          continue;
        }
        zeros = c == 0 ? zeros + 1 : 0;
        rbsp.push_back(c);
      }
    }
    std::uint32_t bit() {
      if (at >= rbsp.size() * 8) {
        ADD_FAILURE() << "a NAL unit ends inside its header";
        return 0;
      }
      const std::uint32_t v = (rbsp[at / 8] >> (7 - at % 8)) & 1u;
      ++at;
      return v;
    }
    std::uint32_t u(int n) {
      std::uint32_t v = 0;
      for (int k = 0; k < n; ++k) v = (v << 1) | bit();
      return v;
    }
    std::uint32_t ue() {
      int zeros = 0;
      while (bit() == 0 && zeros < 32) ++zeros;
      return (std::uint32_t(1) << zeros) - 1 + u(zeros);
    }
  };

  static std::vector<std::vector<std::uint8_t>> units(const std::vector<std::uint8_t>& au) {
    std::vector<std::vector<std::uint8_t>> out;
    std::size_t k = 0, start = std::string::npos;
    while (k + 2 < au.size()) {
      if (au[k] == 0 && au[k + 1] == 0 && au[k + 2] == 1) {
        if (start != std::string::npos) {
          std::size_t end = k;
          while (end > start && au[end - 1] == 0) --end;  // a 4-byte start code's leading zero
          out.emplace_back(au.begin() + std::ptrdiff_t(start), au.begin() + std::ptrdiff_t(end));
        }
        k += 3;
        start = k;
      } else {
        ++k;
      }
    }
    if (start != std::string::npos) out.emplace_back(au.begin() + std::ptrdiff_t(start), au.end());
    return out;
  }

  void sps(Bits& b) {
    const std::uint32_t profile = b.u(8);
    b.u(16);  // constraint flags, level_idc
    b.ue();   // seq_parameter_set_id
    if (profile == 100 || profile == 110 || profile == 122 || profile == 244 || profile == 44 ||
        profile == 83 || profile == 86 || profile == 118 || profile == 128 || profile == 138 ||
        profile == 139 || profile == 134 || profile == 135) {
      if (b.ue() == 3) b.u(1);  // chroma_format_idc, separate_colour_plane_flag
      b.ue();                   // bit_depth_luma_minus8
      b.ue();                   // bit_depth_chroma_minus8
      b.u(1);                   // qpprime_y_zero_transform_bypass_flag
      EXPECT_EQ(b.u(1), 0u) << "scaling matrices in the SPS (this reader skips none)";
    }
    log2_max_frame_num_ = int(b.ue()) + 4;
    max_frame_num_ = std::uint32_t(1) << log2_max_frame_num_;
  }

  int log2_max_frame_num_ = 0;
  std::uint32_t max_frame_num_ = 0;
};

// Where a viewer's stream breaks its reference chain: its first frame is no IDR, or a P picture
// lacks the reference before it (a frame replaced unsent, and no IDR after the gap). Empty when
// a decoder gets every reference it needs.
std::string chain_break(const std::vector<protocol::ReceivedFrame>& frames) {
  SliceHeaders slices;
  SliceHeaders::Picture before;
  for (std::size_t k = 0; k < frames.size(); ++k) {
    const auto& f = frames[k];
    const SliceHeaders::Picture p = slices.read(f.payload);
    const std::string at = "frame " + std::to_string(f.header.frame);
    if (!p.after_sps) return at + ": a slice before any SPS";
    if (p.idr != key(f)) return at + ": the key flag is not the IDR's";
    if (k == 0 && !p.idr) return at + ": a viewer's first frame must be an IDR";
    if (k > 0 && !p.idr) {
      const std::uint32_t next =
          before.reference ? (before.frame_num + 1) % slices.max_frame_num() : before.frame_num;
      if (p.frame_num != next)
        return at + " follows " + std::to_string(frames[k - 1].header.frame) +
               " but lacks a reference between them and is no IDR";
    }
    before = p;
  }
  return {};
}

// Every frame a viewer received, decoded in order: each one must decode, and none lacks its
// reference. Returns the last picture.
protocol::Picture decode_all(const std::vector<protocol::ReceivedFrame>& frames) {
  EXPECT_EQ(chain_break(frames), "");
  protocol::H264Decoder dec;
  std::optional<protocol::Picture> last;
  for (const auto& f : frames) {
    EXPECT_EQ(f.header.format, PixelFormat::h264);
    auto pic =
        dec.decode(f.payload.data(), f.payload.size(), int(f.header.width), int(f.header.height));
    EXPECT_TRUE(pic) << "frame " << f.header.frame << " gave no picture";
    if (pic) last = std::move(pic);
  }
  return last.value_or(protocol::Picture{});
}

TEST(Video, AnH264StreamDecodesToTheRaw16ImageOfItsSpec) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(96, 15, PixelFormat::h264);
  spec.detector.cols = 95;  // odd: padded to 96 in the stream, cropped back by the client
  spec.detector.rows = 71;
  spec.adaptive = false;
  spec.pose.primary_deg = 20;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 20; }, 20s));
  std::vector<protocol::ReceivedFrame> frames;
  {
    std::lock_guard lock(c.mutex);
    frames = c.frames;
  }
  const protocol::Picture pic = decode_all(frames);
  ASSERT_EQ(pic.width, 95);
  ASSERT_EQ(pic.height, 71);
  const auto& first = frames.front().payload;
  ASSERT_GT(first.size(), 5u);
  EXPECT_TRUE(first[0] == 0 && first[1] == 0 && (first[2] == 1 || (first[2] == 0 && first[3] == 1)))
      << "an Annex-B start code";
  int keys = 0;
  for (const auto& f : frames) keys += key(f);
  EXPECT_EQ(keys, 1) << "one IDR for one viewer of a still C-arm";
  // The chain check sees a lost reference that the decoder would conceal.
  {
    auto broken = frames;
    broken.erase(broken.begin() + 5);
    EXPECT_NE(chain_break(broken), "");
    broken = frames;
    broken.erase(broken.begin());
    EXPECT_NE(chain_break(broken), "");
  }
  // A still picture's later frames are a few bytes of skipped macroblocks.
  EXPECT_LT(frames.back().payload.size(), 200u);

  // The same spec as raw16, one shot: the decoded picture is its image to a grey level or two.
  const auto r = http_request(
      d.url(), "POST", "/v1/render",
      R"({"format":"raw16","adaptive":false,"detector":{"cols":95,"rows":71},"pose":{"primary_deg":20}})");
  ASSERT_EQ(r.status, 200) << r.body;
  ASSERT_EQ(r.body.size(), 95u * 71 * 2);
  double sum = 0, worst = 0;
  for (std::size_t k = 0; k < pic.grey.size(); ++k) {
    std::uint16_t v;
    std::memcpy(&v, r.body.data() + 2 * k, 2);
    const double diff = std::abs(double(pic.grey[k]) - v / 257.0);
    sum += diff;
    worst = std::max(worst, diff);
  }
  const double mean = sum / double(pic.grey.size());
  std::printf("h264 against raw16: mean |diff| %.3f grey levels, worst %.1f\n", mean, worst);
  EXPECT_LT(mean, 1.0);
  EXPECT_LT(worst, 16.0);

  // ffprobe reads the dumped stream as H.264 of the padded size (where ffmpeg is installed).
  if (std::system("command -v ffprobe > /dev/null 2>&1") == 0) {
    const fs::path dump = scratch("h264") / "stream.h264";
    {
      std::ofstream out(dump, std::ios::binary);
      for (const auto& f : frames)
        out.write(reinterpret_cast<const char*>(f.payload.data()),
                  std::streamsize(f.payload.size()));
    }
    const std::string cmd =
        "ffprobe -v error -select_streams v:0 -count_frames -show_entries "
        "stream=codec_name,width,height,nb_read_frames,has_b_frames -of csv=p=0 " +
        dump.string();
    std::string out;
    if (FILE* p = ::popen(cmd.c_str(), "r")) {
      char buf[256];
      while (std::fgets(buf, sizeof buf, p)) out += buf;
      ::pclose(p);
    }
    EXPECT_EQ(out, "h264,96,72,0," + std::to_string(frames.size()) + "\n");
  } else {
    std::printf("(ffprobe not installed: the dump is not checked)\n");
  }
}

TEST(Video, AViewerThatJoinsOrAsksGetsAnIdr) {
  Daemon d({});
  Collector a;
  SessionClient s(d.url(), small_spec(64, 20, PixelFormat::h264), a.handlers());
  ASSERT_TRUE(a.wait([&] { return a.frames.size() >= 5; }));
  // A second viewer of the same session starts on an IDR made for it.
  Collector b;
  SessionClient late(d.url(), s.session_id(), b.handlers());
  ASSERT_TRUE(b.wait([&] { return b.frames.size() >= 5; }));
  std::vector<protocol::ReceivedFrame> fb;
  {
    std::lock_guard lock(b.mutex);
    fb = b.frames;
  }
  decode_all(fb);
  // `keyframe` asks for one: an IDR among the frames that reflect it.
  const std::uint64_t seq = s.send(protocol::Keyframe{});
  ASSERT_TRUE(a.wait([&] {
    return std::any_of(a.frames.begin(), a.frames.end(),
                       [&](const auto& f) { return f.header.last_seq >= seq && key(f); });
  }));
  std::vector<protocol::ReceivedFrame> fa;
  {
    std::lock_guard lock(a.mutex);
    fa = a.frames;
  }
  decode_all(fa);  // the first viewer's stream stays decodable through both IDRs
  int keys = 0;
  for (const auto& f : fa) keys += key(f);
  EXPECT_GE(keys, 3) << "its own, the joiner's and the keyframe control's";
}

// A flood of `keyframe` controls (the per-connection cap lets 200 a second through) makes at
// most one IDR a quarter of a second: the stream's size stays bounded.
TEST(Video, AKeyframeFloodIsBounded) {
  Daemon d({});
  Collector c;
  SessionClient s(d.url(), small_spec(64, 20, PixelFormat::h264), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  const std::size_t from = c.frame_count();
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - t0 < 2s) {
    s.send(protocol::Keyframe{});
    std::this_thread::sleep_for(10ms);
  }
  std::vector<protocol::ReceivedFrame> frames;
  {
    std::lock_guard lock(c.mutex);
    frames = c.frames;
  }
  int keys = 0;
  for (std::size_t k = from; k < frames.size(); ++k) keys += key(frames[k]);
  std::printf("%zu frames, %d IDRs in 2 s of keyframe controls\n", frames.size() - from, keys);
  EXPECT_GE(keys, 4);
  EXPECT_LE(keys, 10) << "at most one IDR a quarter second (and one at either end)";
  decode_all(frames);
}

// A viewer that reads too slowly for the stream (a 16 KiB receive buffer, 6 reads a second)
// loses frames to latest-wins, never its decoder's reference: after each gap comes an IDR, and
// every frame it gets decodes. The other viewer of the session keeps its rate.
TEST(Video, AViewerThatFallsBehindResumesAtAnIdrAndCostsTheOtherNothing) {
  Daemon d({});
  SessionSpec spec = small_spec(256, 20, PixelFormat::h264);
  spec.effects.noise = true;  // noise is incompressible: frames of several kB
  spec.video_kbps = 20000;
  Collector fast;
  SessionClient s(d.url(), spec, fast.handlers());
  ASSERT_TRUE(fast.wait([&] { return fast.frames.size() >= 3; }));

  boost::asio::io_context ioc;
  RawWebSocket slow(ioc);
  auto& sock = beast::get_lowest_layer(slow).socket();
  sock.open(boost::asio::ip::tcp::v4());
  sock.set_option(boost::asio::socket_base::receive_buffer_size(16 * 1024));
  const auto port = static_cast<unsigned short>(std::stoi(d.url().substr(d.url().rfind(':') + 1)));
  sock.connect({boost::asio::ip::make_address("127.0.0.1"), port});
  slow.handshake("127.0.0.1", "/v1/sessions/" + s.session_id() + "/ws");
  slow.read_message_max(64 << 20);

  const std::size_t fast_from = fast.frame_count();
  const double t0 = protocol::steady_seconds();
  std::vector<protocol::ReceivedFrame> got;
  while (protocol::steady_seconds() - t0 < 5) {
    beast::flat_buffer buf;
    slow.read(buf);
    if (slow.got_text()) continue;
    const auto* p = static_cast<const std::uint8_t*>(buf.cdata().data());
    protocol::ReceivedFrame f;
    f.header = protocol::decode_frame_header(p, buf.size());
    f.payload.assign(p + FrameHeader::kSize, p + buf.size());
    got.push_back(std::move(f));
    std::this_thread::sleep_for(150ms);
  }
  const std::size_t fast_frames = fast.frame_count() - fast_from;
  ASSERT_GE(got.size(), 5u);
  int gaps = 0;
  for (std::size_t k = 1; k < got.size(); ++k)
    gaps += got[k].header.frame != got[k - 1].header.frame + 1;
  std::printf(
      "slow viewer: %zu frames (%zu bytes the last), %d gaps; the other: %zu frames in "
      "5 s\n",
      got.size(), got.back().payload.size(), gaps, fast_frames);
  EXPECT_GT(gaps, 0) << "the slow viewer lost no frame: the test did not slow it enough";
  decode_all(got);
  EXPECT_GE(double(fast_frames), 5 * 20 * 0.8) << "the other viewer's rate fell";
  std::vector<protocol::ReceivedFrame> fa;
  {
    std::lock_guard lock(fast.mutex);
    fa = fast.frames;
  }
  decode_all(fa);  // and its stream stays decodable through the IDRs made for the slow one
}

// A session ended while its frames are being encoded: the unit that reaches no viewer must
// leave the encoder threads free (it once deadlocked both: the session asked its stream for a
// key frame from inside the stream's lock). Other sessions go on streaming; SIGTERM still ends
// the daemon.
TEST(Video, SessionsEndedMidStreamLeaveTheEncodersFree) {
  Daemon d({});
  for (int round = 0; round < 6; ++round) {
    Collector c;
    SessionSpec spec = small_spec(1024, 30, PixelFormat::h264);
    spec.effects.noise = true;  // tens of ms on an encoder thread: the session ends inside them
    auto s = std::make_unique<SessionClient>(d.url(), spec, c.handlers());
    ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; })) << "round " << round;
    s->remove();  // DELETE while frames are in flight
    s.reset();
  }
  Collector after;
  SessionClient s(d.url(), small_spec(128, 20, PixelFormat::h264), after.handlers());
  EXPECT_TRUE(after.wait([&] { return after.frames.size() >= 10; }))
      << "a new session got no frames: the encoder threads are stuck";
}

}  // namespace
}  // namespace fluoro::test
