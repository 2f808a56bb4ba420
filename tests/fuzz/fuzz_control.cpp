// libFuzzer: a WebSocket control message as fluorod parses it. Every input is either refused
// with a ProtocolError or parses; what parses writes back as JSON that parses to the same type.
#include <cstdint>
#include <cstdlib>
#include <string>

#include "fluoro/protocol/messages.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const auto c = fluoro::protocol::parse_control(text);
    const auto again = fluoro::protocol::parse_control(fluoro::protocol::to_json(c));
    if (again.seq != c.seq || again.body.index() != c.body.index()) std::abort();
  } catch (const fluoro::protocol::ProtocolError& e) {
    // The refusal's text is echoed to the client: it must be well-formed once made printable,
    // and error_event must always produce JSON.
    (void)fluoro::protocol::error_event(std::nullopt, "bad_request", e.field(), e.what());
  }
  return 0;
}
