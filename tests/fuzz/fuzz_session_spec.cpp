// libFuzzer: a session spec (POST /v1/sessions, PATCH) as fluorod parses it.
#include <cstdint>
#include <cstdlib>
#include <string>

#include "fluoro/protocol/messages.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const auto s = fluoro::protocol::parse_session_spec(text);
    (void)fluoro::protocol::parse_session_spec(
        fluoro::protocol::to_json(s));  // what it writes, it reads
  } catch (const fluoro::protocol::ProtocolError& e) {
    (void)fluoro::protocol::error_event(std::nullopt, "bad_request", e.field(), e.what());
  }
  return 0;
}
