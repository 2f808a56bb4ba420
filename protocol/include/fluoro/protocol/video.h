// The client's side of h264 frames (docs/PROTOCOL.md, "H.264 frames"): libavcodec's decoder
// behind this header (video.cpp), opened at run time: a program that links this library starts
// where libavcodec is not installed, and a decoder made there throws. One decoder a stream:
// feed it every frame's payload in order.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace fluoro::protocol {

struct Picture {
  int width = 0, height = 0;       // cropped to the frame header's width and height
  std::vector<std::uint8_t> grey;  // the display image's grey levels (luma), row-major
};

class H264Decoder {
 public:
  // Throws std::runtime_error when libavcodec is not installed or has no H.264 decoder.
  H264Decoder();
  // Why no decoder can be made here (libavcodec missing), or empty when one can.
  static std::string unavailable();
  ~H264Decoder();
  H264Decoder(const H264Decoder&) = delete;
  H264Decoder& operator=(const H264Decoder&) = delete;

  // One access unit (a frame's payload) and the header's width and height. The picture, or
  // nullopt while the decoder has no picture to give (it has not had an IDR yet). Throws
  // std::runtime_error naming what is wrong with the bytes; the decoder then waits for an IDR.
  std::optional<Picture> decode(const std::uint8_t* data, std::size_t size, int width, int height);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace fluoro::protocol
