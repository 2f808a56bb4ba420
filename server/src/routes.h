// The route table: every route of fluorod once, with its methods, who may call each, how its
// body is read and the handler that answers it. Everything that knows routes is derived from
// it: the router (Server::route), the metric labels (route_template), the 405 answers and
// their Allow header, the body limits and uploads, which requests need no token and which
// upgrade to a stream (http_connection.cpp). Plain data and functions of a request's path and
// method (no network, no Server), so they are unit-tested and fuzzed directly (tests/fuzz).
#pragma once

#include <string>
#include <string_view>
#include <vector>

namespace fluoro::server {

// Who may call a route's method.
enum class Access {
  open,       // anyone, without a token (probes)
  principal,  // a token's holder, trainee or operator (anyone on an open server)
  operator_,  // an operator's token; a trainee's is refused 403 naming the work
};

// A request's body, which decides how the network side reads it.
enum class Body {
  none,       // none expected: one sent is read up to kMaxJsonBody and ignored
  json,       // JSON, at most kMaxJsonBody
  session,    // a session spec (or a one-shot render's), at most kMaxSessionBody for its devices
  upload,     // a volume file, streamed to disk (at most --max-upload-mb)
  websocket,  // none: the connection upgrades to the session's WebSocket
  mjpeg,      // none: the connection becomes the session's MJPEG stream
};

// The code that answers a route: one case of Server::route's switch (api.cpp) each, but for
// the streams, which the network side upgrades before any handler could run.
enum class Handler {
  health,
  metrics,
  index,
  openapi,
  files,
  volumes,
  upload,
  volume,
  vessels,
  sessions,
  session,
  runs,        // a session's runs, and one of them
  record,      // a session's record, live or ended (/v1/sessions/{id}/record, /v1/records/{id})
  records,     // the records the caller may see
  rdsr,        // a record as a DICOM X-Ray Radiation Dose SR
  record_run,  // a record's run as DICOM: the live session's, or the file --state-dir kept
  render,
  stream,
};

struct MethodRule {
  std::string_view method;  // "GET"
  Access access;
  Body body;
  std::string_view work = {};  // an operator's: what a trainee is told it may not do
};

struct Route {
  // "/v1/sessions/{id}/runs/{run}": a "{...}" segment matches any one segment. Also the route's
  // metric label.
  std::string_view path;
  Handler handler;
  std::vector<MethodRule> methods;  // in the order Allow lists them

  const MethodRule* rule(std::string_view method) const;  // null: not one of its methods
  bool open() const;                                      // every method open
  Body stream() const;  // websocket or mjpeg for a stream route, else none
};

// Every route. The first that matches a path answers it: a literal segment comes before a
// parameter in its place ("/v1/volumes/upload" before "/v1/volumes/{id}").
const std::vector<Route>& routes();

struct RouteMatch {
  const Route* route = nullptr;     // null: no route has the path
  std::vector<std::string> params;  // its "{...}" segments, in order (not decoded)
};
// Matched by segments, as split_path takes them apart ("/v1//sessions/x/" is /v1/sessions/{id}).
RouteMatch match_route(const std::string& path);

// Whether the path is under /v1 (its first segment); outside it, a path no route has is one of
// the page's static files.
bool api_path(const std::string& path);

// The route a path takes, as its template: one of a fixed set, so that a metric's label cannot
// grow with what clients send. "static" for the page's files, "other" for a path under /v1 no
// route has (and for "": refused before the target was read).
std::string route_template(const std::string& path);

// The route's methods as an Allow header lists them (RFC 9110 10.2.1): "GET, POST".
std::string allowed_methods(const Route& route);

// Whether a request may go without a token: an open route's method (any method of a route open
// to all, so that its 405 needs none either), or a GET of the page's static files.
bool needs_token(const RouteMatch& match, const std::string& path, std::string_view method);

// How the network side reads the request's body: its method's rule, or none (refused 404 or
// 405 after it is read).
Body body_of(const RouteMatch& match, std::string_view method);

}  // namespace fluoro::server
