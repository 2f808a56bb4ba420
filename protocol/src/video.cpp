#include "fluoro/protocol/video.h"

#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <string>

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavutil/error.h>
#include <libavutil/frame.h>
#include <libavutil/log.h>
}

namespace fluoro::protocol {
namespace {

std::string av_error(int e) {
  char buf[AV_ERROR_MAX_STRING_SIZE] = {};
  av_strerror(e, buf, sizeof buf);
  return buf;
}

}  // namespace

struct H264Decoder::Impl {
  AVCodecContext* ctx = nullptr;
  AVFrame* frame = nullptr;
  AVPacket* packet = nullptr;
  ~Impl() {
    av_packet_free(&packet);
    av_frame_free(&frame);
    avcodec_free_context(&ctx);
  }
};

H264Decoder::H264Decoder() : impl_(std::make_unique<Impl>()) {
  static const bool quiet = [] {  // a bad access unit is said in the exception, not on stderr
    av_log_set_level(AV_LOG_QUIET);
    return true;
  }();
  (void)quiet;
  const AVCodec* codec = avcodec_find_decoder(AV_CODEC_ID_H264);
  if (!codec) throw std::runtime_error("H.264: this libavcodec has no H.264 decoder");
  Impl& m = *impl_;
  m.ctx = avcodec_alloc_context3(codec);
  m.frame = av_frame_alloc();
  m.packet = av_packet_alloc();
  if (!m.ctx || !m.frame || !m.packet) throw std::runtime_error("H.264: out of memory");
  m.ctx->thread_count = 1;  // frame threads would hold pictures back
  m.ctx->flags |= AV_CODEC_FLAG_LOW_DELAY;
  if (const int e = avcodec_open2(m.ctx, codec, nullptr); e < 0)
    throw std::runtime_error("H.264: the decoder did not open: " + av_error(e));
}

H264Decoder::~H264Decoder() = default;

std::optional<Picture> H264Decoder::decode(const std::uint8_t* data, std::size_t size, int width,
                                           int height) {
  Impl& m = *impl_;
  if (size == 0 || size > std::size_t(1) << 30)
    throw std::runtime_error("H.264: an access unit of " + std::to_string(size) + " bytes");
  if (const int e = av_new_packet(m.packet, int(size)); e < 0)
    throw std::runtime_error("H.264: " + av_error(e));
  std::memcpy(m.packet->data, data, size);
  const int sent = avcodec_send_packet(m.ctx, m.packet);
  av_packet_unref(m.packet);
  if (sent < 0 && sent != AVERROR(EAGAIN))
    throw std::runtime_error("H.264: the access unit did not decode: " + av_error(sent));
  std::optional<Picture> out;
  for (;;) {
    const int e = avcodec_receive_frame(m.ctx, m.frame);
    if (e == AVERROR(EAGAIN) || e == AVERROR_EOF) break;
    if (e < 0) throw std::runtime_error("H.264: decoding failed: " + av_error(e));
    const AVFrame& f = *m.frame;
    if (f.width < width || f.height < height) {
      av_frame_unref(m.frame);
      throw std::runtime_error("H.264: a " + std::to_string(f.width) + " x " +
                               std::to_string(f.height) + " picture for a " +
                               std::to_string(width) + " x " + std::to_string(height) + " frame");
    }
    Picture p;
    p.width = width;
    p.height = height;
    p.grey.resize(std::size_t(width) * std::size_t(height));
    for (int y = 0; y < height; ++y)
      std::memcpy(p.grey.data() + std::ptrdiff_t(y) * width,
                  f.data[0] + std::ptrdiff_t(y) * f.linesize[0], std::size_t(width));
    av_frame_unref(m.frame);
    out = std::move(p);
  }
  return out;
}

}  // namespace fluoro::protocol
