#include "fluoro/sim/payload.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <memory>
#include <stdexcept>

#include <turbojpeg.h>

#include "fluoro/renderer/image_io.h"
#include "fluoro/sim/video.h"

namespace fluoro::sim {
namespace {

template <class T>
void put_le(std::uint8_t* out, T v) {
  std::memcpy(out, &v, sizeof v);
  if constexpr (std::endian::native == std::endian::big) std::reverse(out, out + sizeof v);
}

std::vector<std::uint8_t> jpeg(const std::vector<std::uint8_t>& grey, int cols, int rows,
                               int quality) {
  std::unique_ptr<void, int (*)(tjhandle)> tj(tjInitCompress(), tjDestroy);
  if (!tj) throw std::runtime_error(std::string("JPEG encoder: ") + tjGetErrorStr2(nullptr));
  unsigned char* buf = nullptr;
  unsigned long size = 0;
  if (tjCompress2(tj.get(), grey.data(), cols, 0, rows, TJPF_GRAY, &buf, &size, TJSAMP_GRAY,
                  quality, TJFLAG_FASTDCT) != 0) {
    const std::string why = tjGetErrorStr2(tj.get());
    tjFree(buf);
    throw std::runtime_error("JPEG encoding failed: " + why);
  }
  std::vector<std::uint8_t> out(buf, buf + size);
  tjFree(buf);
  return out;
}

DisplayOptions display_options(const EncodeOptions& o, int bits) {
  DisplayOptions d;
  d.radiograph = o.radiograph;
  d.window_lo = o.window_lo;
  d.window_hi = o.window_hi;
  d.bits = bits;
  return d;
}

}  // namespace

const char* content_type(protocol::PixelFormat f) {
  switch (f) {
    case protocol::PixelFormat::jpeg:
      return "image/jpeg";
    case protocol::PixelFormat::png16:
      return "image/png";
    case protocol::PixelFormat::h264:
      return "video/h264";
    default:
      return "application/octet-stream";
  }
}

std::vector<std::uint8_t> display_grey(const Image& p, const EncodeOptions& o) {
  const Image display = display_image(p, display_options(o, 8));
  std::vector<std::uint8_t> grey(display.px.size());
  for (std::size_t k = 0; k < grey.size(); ++k)
    grey[k] = static_cast<std::uint8_t>(std::lround(display.px[k] * 255.0));
  return grey;
}

std::vector<std::uint8_t> encode_payload(const Image& p, protocol::PixelFormat f,
                                         const EncodeOptions& o) {
  using protocol::PixelFormat;
  if (f == PixelFormat::float32) {
    std::vector<std::uint8_t> out(p.px.size() * 4);
    for (std::size_t k = 0; k < p.px.size(); ++k) put_le(out.data() + 4 * k, float(p.px[k]));
    return out;
  }
  if (f == PixelFormat::jpeg) return jpeg(display_grey(p, o), p.cols, p.rows, o.jpeg_quality);
  if (f == PixelFormat::h264) {
    VideoOptions v;
    v.width = p.cols;
    v.height = p.rows;
    v.grain = o.grain;
    H264Encoder one(v);
    return one.encode(display_grey(p, o).data(), true).bytes;
  }
  const Image display = display_image(p, display_options(o, 16));
  if (f == PixelFormat::png16) {
    auto png = encode_png(display, 16);
    return {png.begin(), png.end()};
  }
  const std::vector<std::uint16_t> grey = display_u16(display);
  std::vector<std::uint8_t> out(grey.size() * 2);
  for (std::size_t k = 0; k < grey.size(); ++k) put_le(out.data() + 2 * k, grey[k]);
  return out;
}

}  // namespace fluoro::sim
