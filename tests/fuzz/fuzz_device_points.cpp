// libFuzzer: a binary WebSocket message (FLDP point update) as fluorod parses it. Every input is
// either refused with a ProtocolError or parses; what parses encodes back to the same bytes, and
// its seq is the one an error event would have named.
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <string>
#include <variant>

#include "fluoro/protocol/messages.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  try {
    const auto c = fluoro::protocol::parse_device_points(data, size);
    const auto& p = std::get<fluoro::protocol::DevicePoints>(c.body);
    const auto again = fluoro::protocol::encode_device_points(c.seq, p);
    if (again.size() != size || std::memcmp(again.data(), data, size) != 0) std::abort();
    if (fluoro::protocol::device_points_seq(data, size) != c.seq) std::abort();
  } catch (const fluoro::protocol::ProtocolError& e) {
    (void)fluoro::protocol::error_event(fluoro::protocol::device_points_seq(data, size),
                                        "bad_request", e.field(), e.what());
  }
  return 0;
}
