// libFuzzer: what fluorod does with a request's target and headers before any route runs:
// path segments, the query, the route table's match (its parameters, the token and body it
// asks), the metric labels, the request id, the token, Host and Origin checks, and the token
// file's parser. Nothing may crash; every message made from the input stays printable.
#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <stdexcept>
#include <string>

#include "auth.h"
#include "fluoro/protocol/messages.h"
#include "routes.h"
#include "routing.h"

using namespace fluoro::server;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string in(reinterpret_cast<const char*>(data), size);
  const auto q = in.find('?');
  const std::string path = in.substr(0, q), query = q == std::string::npos ? "" : in.substr(q + 1);
  for (const auto& seg : split_path(path))
    if (seg.empty() || seg.find('/') != std::string::npos) std::abort();
  for (const auto& [k, v] : parse_query(query)) (void)fluoro::protocol::printable(k + v);
  // A route's parameters are whole segments, one for each "{...}" of its template.
  const RouteMatch m = match_route(path);
  if (m.route) {
    const auto braces = std::count(m.route->path.begin(), m.route->path.end(), '{');
    if (m.params.size() != std::size_t(braces)) std::abort();
    for (const auto& p : m.params)
      if (p.empty() || p.find('/') != std::string::npos) std::abort();
    (void)allowed_methods(*m.route);
  }
  (void)needs_token(m, path, in);
  (void)body_of(m, in);
  // A metric label from a route or a method is one of a fixed set, whatever the client sent.
  const std::string route = route_template(path);
  if (route != "static" && route != "other" && route.rfind('/', 0) != 0) std::abort();
  if (m.route && route != m.route->path) std::abort();
  if (route.size() > 32 || method_label(in).size() > 7) std::abort();
  if (valid_request_id(in) && fluoro::protocol::printable(in, 200) != in) std::abort();
  (void)bearer_token(in);
  (void)host_allowed(in, {}, true);
  (void)origin_allowed(in, path, "http", {});
  const std::string p = fluoro::protocol::printable(in, 64);
  if (fluoro::protocol::printable(p, 1000) != p) std::abort();  // printable output is a fixed point
  try {
    (void)TokenStore::from_text(in);
  } catch (const std::invalid_argument&) {
  }
  return 0;
}
