#include "fluoro/sim/video.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavutil/error.h>
#include <libavutil/frame.h>
#include <libavutil/log.h>
#include <libavutil/opt.h>
}

namespace fluoro::sim {
namespace {

std::string av_error(int e) {
  char buf[AV_ERROR_MAX_STRING_SIZE] = {};
  av_strerror(e, buf, sizeof buf);
  return buf;
}

struct ContextFree {
  void operator()(AVCodecContext* c) const { avcodec_free_context(&c); }
};
struct FrameFree {
  void operator()(AVFrame* f) const { av_frame_free(&f); }
};
struct PacketFree {
  void operator()(AVPacket* p) const { av_packet_free(&p); }
};

// libx264's statistics and libavcodec's notes would go to stderr, fluorod's log: only what fails
// is said, in the exceptions below.
void quiet() {
  static const bool once = [] {
    av_log_set_level(AV_LOG_QUIET);
    return true;
  }();
  (void)once;
}

}  // namespace

int video_max_kbps(const VideoOptions& o) {
  if (o.max_kbps > 0) return o.max_kbps;
  const double mpx = double(o.width) * double(o.height) / 1e6;
  return std::max(kMinAutoKbps, int(std::lround(kAutoKbpsPerMpx * mpx * o.fps / 30)));
}

struct H264Encoder::Impl {
  VideoOptions o;
  std::unique_ptr<AVCodecContext, ContextFree> ctx;
  std::unique_ptr<AVFrame, FrameFree> frame;
  std::unique_ptr<AVPacket, PacketFree> packet;
  std::uint64_t pictures = 0;
  int kbps = 0;  // the ceiling now
  void apply(int k) {
    kbps = k;
    ctx->rc_max_rate = std::int64_t(k) * 1000;
    ctx->rc_buffer_size = int(std::lround(k * 1000 / o.fps));  // one frame's worth
  }
};

H264Encoder::H264Encoder(const VideoOptions& o) : impl_(std::make_unique<Impl>()) {
  quiet();
  Impl& m = *impl_;
  m.o = o;
  if (o.width < 1 || o.height < 1 || !(o.fps > 0))
    throw std::runtime_error("H.264: a " + std::to_string(o.width) + " x " +
                             std::to_string(o.height) + " picture cannot be encoded");
  const AVCodec* codec = avcodec_find_encoder_by_name("libx264");
  if (!codec) throw std::runtime_error("H.264: this libavcodec has no libx264 encoder");
  m.ctx.reset(avcodec_alloc_context3(codec));
  m.frame.reset(av_frame_alloc());
  m.packet.reset(av_packet_alloc());
  if (!m.ctx || !m.frame || !m.packet) throw std::runtime_error("H.264: out of memory");
  AVCodecContext& c = *m.ctx;
  // 4:2:0 wants even sizes: the last row and column are repeated into the padding.
  c.width = (o.width + 1) / 2 * 2;
  c.height = (o.height + 1) / 2 * 2;
  c.pix_fmt = AV_PIX_FMT_YUV420P;
  c.color_range = AVCOL_RANGE_JPEG;  // full range: a grey level is its luma, unscaled
  const int fps = std::max(1, int(std::lround(o.fps)));
  c.time_base = AVRational{1, fps};
  c.framerate = AVRational{fps, 1};
  c.max_b_frames = 0;
  c.gop_size = 10 * fps;  // a key frame every 10 s at least; viewers ask for more (Session)
  c.thread_count = 1;     // one core a stream: streams run side by side on the encoder pool
  m.apply(video_max_kbps(o));
  av_opt_set(c.priv_data, "preset", "veryfast", 0);
  av_opt_set(c.priv_data, "tune", "zerolatency", 0);
  av_opt_set_int(c.priv_data, "forced-idr", 1, 0);  // a forced key frame is an IDR
  // No IDR of x264's own at a "scene cut" (noise looks like one to it): key frames come when
  // the stream starts, when a viewer needs one, and every gop_size.
  av_opt_set(c.priv_data, "x264-params", "scenecut=0", 0);
  // CRF 0 is lossless, which no VBV bounds: 1 is the best quality a ceiling still holds.
  av_opt_set_double(c.priv_data, "crf", std::clamp(o.crf, 1, 51), 0);
  if (const int e = avcodec_open2(&c, codec, nullptr); e < 0)
    throw std::runtime_error("H.264: libx264 refused " + std::to_string(c.width) + " x " +
                             std::to_string(c.height) + ": " + av_error(e));
  AVFrame& f = *m.frame;
  f.format = c.pix_fmt;
  f.width = c.width;
  f.height = c.height;
  f.color_range = AVCOL_RANGE_JPEG;
  if (const int e = av_frame_get_buffer(&f, 0); e < 0)
    throw std::runtime_error("H.264: no picture buffer: " + av_error(e));
}

H264Encoder::~H264Encoder() = default;

const VideoOptions& H264Encoder::options() const { return impl_->o; }
int H264Encoder::max_kbps() const { return impl_->kbps; }
void H264Encoder::set_max_kbps(int kbps) {
  // libavcodec's libx264 wrapper compares these with x264's before each picture and calls
  // x264_encoder_reconfig when they differ.
  impl_->apply(kbps > 0 ? kbps : video_max_kbps(impl_->o));
}
std::uint64_t H264Encoder::pictures() const { return impl_->pictures; }

H264Encoder::Unit H264Encoder::encode(const std::uint8_t* grey, bool key) {
  Impl& m = *impl_;
  AVFrame& f = *m.frame;
  if (const int e = av_frame_make_writable(&f); e < 0)
    throw std::runtime_error("H.264: picture buffer: " + av_error(e));
  const int w = m.o.width, h = m.o.height;
  for (int y = 0; y < f.height; ++y) {
    std::uint8_t* row = f.data[0] + std::ptrdiff_t(y) * f.linesize[0];
    std::memcpy(row, grey + std::ptrdiff_t(std::min(y, h - 1)) * w, std::size_t(w));
    if (f.width > w) row[w] = row[w - 1];
  }
  for (int plane = 1; plane < 3; ++plane)  // grey: no colour
    for (int y = 0; y < f.height / 2; ++y)
      std::memset(f.data[plane] + std::ptrdiff_t(y) * f.linesize[plane], 128,
                  std::size_t(f.width / 2));
  f.pts = std::int64_t(m.pictures);
  f.pict_type = key ? AV_PICTURE_TYPE_I : AV_PICTURE_TYPE_NONE;
  if (const int e = avcodec_send_frame(m.ctx.get(), &f); e < 0)
    throw std::runtime_error("H.264: encoding failed: " + av_error(e));
  Unit out;
  for (;;) {  // zero latency: the picture's access unit comes out now
    const int e = avcodec_receive_packet(m.ctx.get(), m.packet.get());
    if (e == AVERROR(EAGAIN) || e == AVERROR_EOF) break;
    if (e < 0) throw std::runtime_error("H.264: encoding failed: " + av_error(e));
    const AVPacket& p = *m.packet;
    out.bytes.insert(out.bytes.end(), p.data, p.data + p.size);
    out.key = out.key || (p.flags & AV_PKT_FLAG_KEY) != 0;
    av_packet_unref(m.packet.get());
  }
  if (out.bytes.empty())
    throw std::runtime_error("H.264: the encoder held picture " + std::to_string(m.pictures) +
                             " back (it must not, with zero latency)");
  ++m.pictures;
  return out;
}

}  // namespace fluoro::sim
