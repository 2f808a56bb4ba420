// libFuzzer: the binary frame header a client decodes. Refused with ProtocolError or decoded;
// a decoded header encodes back to the same bytes' header.
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "fluoro/protocol/messages.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  try {
    const auto h = fluoro::protocol::decode_frame_header(data, size);
    const auto bytes = fluoro::protocol::encode(h);
    const auto back = fluoro::protocol::decode_frame_header(bytes.data(), bytes.size());
    if (back.frame != h.frame || back.width != h.width || back.height != h.height) std::abort();
  } catch (const fluoro::protocol::ProtocolError&) {
  }
  return 0;
}
