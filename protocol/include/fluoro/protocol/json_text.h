// JSON text that is always valid UTF-8, for everything fluorod sends. nlohmann's plain dump()
// throws on invalid UTF-8, and a client's bytes (a JSON parser's "last read" excerpt, a file
// name, a request target) reach error messages: dump() with U+FFFD in their place instead.
#pragma once

#include <string>

#include <nlohmann/json.hpp>

namespace fluoro::protocol {

inline std::string dump(const nlohmann::json& j) {
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

}  // namespace fluoro::protocol
