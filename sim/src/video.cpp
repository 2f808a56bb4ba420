#include "fluoro/sim/video.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>

#include <x264.h>

namespace fluoro::sim {

int video_max_kbps(const VideoOptions& o) {
  if (o.max_kbps > 0) return o.max_kbps;
  const double mpx = double(o.width) * double(o.height) / 1e6;
  const double per_mpx = o.grain ? kGrainKbpsPerMpx : kAutoKbpsPerMpx;
  return std::max(kMinAutoKbps, int(std::lround(per_mpx * mpx * o.fps / 30)));
}

int video_crf(const VideoOptions& o) {
  if (o.crf == 0) return o.grain ? kGrainCrf : kDefaultCrf;
  return std::clamp(o.crf, 1, 51);
}

struct H264Encoder::Impl {
  VideoOptions o;
  x264_param_t param{};
  x264_t* enc = nullptr;
  x264_picture_t in{};
  bool in_allocated = false;
  std::uint64_t pictures = 0;
  int kbps = 0;  // the ceiling now
  void ceiling(int k) {
    kbps = k;
    param.rc.i_vbv_max_bitrate = k;
    param.rc.i_vbv_buffer_size = std::max(1, int(std::lround(k / o.fps)));  // one frame's worth
  }
  ~Impl() {
    if (in_allocated) x264_picture_clean(&in);
    if (enc) x264_encoder_close(enc);
  }
};

H264Encoder::H264Encoder(const VideoOptions& o) : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  m.o = o;
  if (o.width < 1 || o.height < 1 || !(o.fps > 0))
    throw std::runtime_error("H.264: a " + std::to_string(o.width) + " x " +
                             std::to_string(o.height) + " picture cannot be encoded");
  x264_param_t& p = m.param;
  // veryfast, zerolatency: no B-frames, no lookahead, no frame threads; each picture's access
  // unit leaves with it.
  if (x264_param_default_preset(&p, "veryfast", "zerolatency") < 0)
    throw std::runtime_error("H.264: libx264 has no veryfast / zerolatency preset");
  // 4:2:0 wants even sizes: the last row and column are repeated into the padding.
  p.i_width = (o.width + 1) / 2 * 2;
  p.i_height = (o.height + 1) / 2 * 2;
  p.i_csp = X264_CSP_I420;
  p.vui.b_fullrange = 1;  // full range: a grey level is its luma, unscaled
  const int fps = std::max(1, int(std::lround(o.fps)));
  p.i_fps_num = std::uint32_t(fps);
  p.i_fps_den = 1;
  p.i_threads = 1;    // one core a stream: streams run side by side on the encoder pool
  p.b_vfr_input = 0;  // the rate control works from fps, not from timestamps
  p.b_sliced_threads = 0;
  p.i_keyint_max = 10 * fps;  // a key frame every 10 s at least; viewers ask for more (Session)
  // No IDR of x264's own at a "scene cut" (noise looks like one to it): key frames come when the
  // stream starts, when a viewer needs one, and every i_keyint_max.
  p.i_scenecut_threshold = 0;
  p.b_repeat_headers = 1;  // SPS and PPS before every IDR: a viewer can start at any
  p.b_annexb = 1;
  p.i_log_level = X264_LOG_NONE;  // failures are said in the exceptions below
  p.rc.i_rc_method = X264_RC_CRF;
  p.rc.f_rf_constant = float(video_crf(o));
  m.ceiling(video_max_kbps(o));
  if (x264_param_apply_profile(&p, "high") < 0)
    throw std::runtime_error("H.264: libx264 refused the High profile");
  m.enc = x264_encoder_open(&p);
  if (!m.enc)
    throw std::runtime_error("H.264: libx264 refused " + std::to_string(p.i_width) + " x " +
                             std::to_string(p.i_height));
  if (x264_picture_alloc(&m.in, X264_CSP_I420, p.i_width, p.i_height) < 0)
    throw std::runtime_error("H.264: no picture buffer");
  m.in_allocated = true;
  for (int plane = 1; plane < 3; ++plane)  // grey: no colour
    std::memset(m.in.img.plane[plane], 128,
                std::size_t(m.in.img.i_stride[plane]) * std::size_t(p.i_height / 2));
}

H264Encoder::~H264Encoder() = default;

const VideoOptions& H264Encoder::options() const { return impl_->o; }
std::uint64_t H264Encoder::pictures() const { return impl_->pictures; }
int H264Encoder::max_kbps() const { return impl_->kbps; }

void H264Encoder::set_max_kbps(int kbps) {
  Impl& m = *impl_;
  m.ceiling(kbps > 0 ? kbps : video_max_kbps(m.o));
  if (x264_encoder_reconfig(m.enc, &m.param) < 0)
    throw std::runtime_error("H.264: libx264 refused a ceiling of " + std::to_string(m.kbps) +
                             " kbit/s");
}

H264Encoder::Unit H264Encoder::encode(const std::uint8_t* grey, bool key) {
  Impl& m = *impl_;
  const int w = m.o.width, h = m.o.height;
  const int padded_w = m.param.i_width, padded_h = m.param.i_height;
  std::uint8_t* luma = m.in.img.plane[0];
  const int stride = m.in.img.i_stride[0];
  for (int y = 0; y < padded_h; ++y) {
    std::uint8_t* row = luma + std::ptrdiff_t(y) * stride;
    std::memcpy(row, grey + std::ptrdiff_t(std::min(y, h - 1)) * w, std::size_t(w));
    if (padded_w > w) row[w] = row[w - 1];
  }
  m.in.i_pts = std::int64_t(m.pictures);
  m.in.i_type = key ? X264_TYPE_IDR : X264_TYPE_AUTO;
  x264_nal_t* nals = nullptr;
  int count = 0;
  x264_picture_t out;
  const int bytes = x264_encoder_encode(m.enc, &nals, &count, &m.in, &out);
  if (bytes < 0) throw std::runtime_error("H.264: encoding failed");
  // Zero latency: the picture's access unit comes out now.
  if (bytes == 0)
    throw std::runtime_error("H.264: the encoder held picture " + std::to_string(m.pictures) +
                             " back (it must not, with zero latency)");
  Unit u;
  // The NAL units of one call lie back to back in x264's buffer.
  u.bytes.assign(nals[0].p_payload, nals[0].p_payload + bytes);
  u.key = out.b_keyframe != 0;
  ++m.pictures;
  return u;
}

}  // namespace fluoro::sim
