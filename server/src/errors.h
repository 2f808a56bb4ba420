// Every refusal the daemon gives: a code, the field it concerns and a message naming the
// problem. http_status() is the one place codes map to HTTP statuses (docs/PROTOCOL.md).
#pragma once

#include <cstdint>
#include <exception>
#include <optional>
#include <stdexcept>
#include <string>

namespace fluoro::server {

enum class ErrorCode {
  bad_request,   // malformed JSON, unknown field, wrong type, NaN, out of range
  unauthorized,  // no token, or a wrong one (--auth-token-file)
  forbidden,     // a path outside the data root, a role without the right, a foreign Origin or Host
  not_found,     // no such volume, session, file or route
  method_not_allowed,
  conflict,           // e.g. deleting a volume sessions still use
  payload_too_large,  // an upload or body over its limit
  unprocessable,      // a file that is not a readable volume (corrupt DICOM, truncated)
  gpu_budget,         // the volume does not fit the GPU memory budget
  too_many_sessions,
  busy,  // a bounded queue is full (uploads, one-shot renders, loads, injections), or a connection
         // cap
  internal,
};

const char* to_string(ErrorCode c);
int http_status(ErrorCode c);

class ApiError : public std::runtime_error {
 public:
  ApiError(ErrorCode code, std::string field, const std::string& message)
      : std::runtime_error(message), code_(code), field_(std::move(field)) {}
  ErrorCode code() const { return code_; }
  const std::string& field() const { return field_; }

 private:
  ErrorCode code_;
  std::string field_;
};

// The one path from an exception to a refusal. An ApiError stays as it is; a client's bad
// message (protocol::ProtocolError) or a setting the renderer refuses (InvalidSetting) becomes
// bad_request naming its field; anything else is a
// failure of ours: internal, logged with `context`, and clients are told only "internal error
// (logged)". Then one form per channel: error_body (HTTP, error_response in server.h) and
// error_event (a session's WebSocket).
ApiError api_error(const std::exception_ptr& e, const std::string& context);

// {"error": {"code": ..., "field": ..., "message": ...}}
std::string error_body(const ApiError& e);
// {"type": "error", "seq"?, "code", "field", "message"}; seq: the control message it answers.
std::string error_event(const ApiError& e, std::optional<std::uint64_t> seq = std::nullopt);

}  // namespace fluoro::server
