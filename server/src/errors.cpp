#include "errors.h"

#include "fluoro/protocol/json_text.h"
#include "fluoro/protocol/messages.h"
#include "fluoro/renderer/renderer.h"
#include "log.h"

namespace fluoro::server {

const char* to_string(ErrorCode c) {
  switch (c) {
    case ErrorCode::bad_request:
      return "bad_request";
    case ErrorCode::unauthorized:
      return "unauthorized";
    case ErrorCode::forbidden:
      return "forbidden";
    case ErrorCode::not_found:
      return "not_found";
    case ErrorCode::method_not_allowed:
      return "method_not_allowed";
    case ErrorCode::conflict:
      return "conflict";
    case ErrorCode::payload_too_large:
      return "payload_too_large";
    case ErrorCode::unprocessable:
      return "unprocessable";
    case ErrorCode::gpu_budget:
      return "gpu_budget";
    case ErrorCode::too_many_sessions:
      return "too_many_sessions";
    case ErrorCode::busy:
      return "busy";
    case ErrorCode::internal:
      return "internal";
  }
  return "internal";
}

int http_status(ErrorCode c) {
  switch (c) {
    case ErrorCode::bad_request:
      return 400;
    case ErrorCode::unauthorized:
      return 401;
    case ErrorCode::forbidden:
      return 403;
    case ErrorCode::not_found:
      return 404;
    case ErrorCode::method_not_allowed:
      return 405;
    case ErrorCode::conflict:
      return 409;
    case ErrorCode::payload_too_large:
      return 413;
    case ErrorCode::unprocessable:
      return 422;
    case ErrorCode::gpu_budget:
      return 507;                       // Insufficient Storage: the GPU budget is full
    case ErrorCode::too_many_sessions:  // Service Unavailable: at --max-sessions
    case ErrorCode::busy:               // or a bounded queue is full
      return 503;
    case ErrorCode::internal:
      return 500;
  }
  return 500;
}

std::string error_body(const ApiError& e) {
  return protocol::dump(nlohmann::json{
      {"error", {{"code", to_string(e.code())}, {"field", e.field()}, {"message", e.what()}}}});
}

ApiError api_error(const std::exception_ptr& e, const std::string& context) {
  try {
    std::rethrow_exception(e);
  } catch (const ApiError& a) {
    return a;
  } catch (const protocol::ProtocolError& p) {
    return ApiError(ErrorCode::bad_request, p.field(), p.what());
  } catch (const InvalidSetting& s) {
    return ApiError(ErrorCode::bad_request, s.field(), s.what());
  } catch (const std::exception& x) {  // a bug or a failure of ours: the log has it
    FLUORO_LOG(error, protocol::printable(context, 200)
                          << ": " << protocol::printable(x.what(), 400));
  } catch (...) {
    FLUORO_LOG(error, protocol::printable(context, 200) << ": unknown exception");
  }
  return ApiError(ErrorCode::internal, "", "internal error (logged)");
}

std::string error_event(const ApiError& e, std::optional<std::uint64_t> seq) {
  return protocol::error_event(seq, to_string(e.code()), e.field(), e.what());
}

}  // namespace fluoro::server
