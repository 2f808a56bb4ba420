// Frame payloads: line integrals turned into the pixel formats of docs/PROTOCOL.md. Every frame
// path (a session's stream, POST /v1/render) encodes here.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/image.h"

namespace fluoro::sim {

struct EncodeOptions {
  int jpeg_quality = 85;
  bool radiograph = false;              // display look (image_io.h DisplayOptions)
  double window_lo = 0, window_hi = 0;  // on p; both 0: automatic (DisplayOptions)
  bool grain = false;                   // quantum noise in the frame (h264: VideoOptions::grain)
};

// The 8-bit grey display image, row-major: what jpeg and h264 frames encode.
std::vector<std::uint8_t> display_grey(const Image& line_integral, const EncodeOptions& o);

// jpeg: 8-bit grey display image (libjpeg-turbo); png16: 16-bit grey display PNG; raw16:
// the 16-bit display image, little-endian, row-major; float32: the line integrals p,
// little-endian float32, row-major (I/I0 = exp(-p)); h264: the display image as one IDR access
// unit (a stream of one picture; a session's stream encodes with its own H264Encoder instead).
std::vector<std::uint8_t> encode_payload(const Image& line_integral, protocol::PixelFormat f,
                                         const EncodeOptions& o);
const char* content_type(protocol::PixelFormat f);

}  // namespace fluoro::sim
