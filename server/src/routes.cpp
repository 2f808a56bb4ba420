#include "routes.h"

#include <algorithm>

#include "routing.h"

namespace fluoro::server {

const std::vector<Route>& routes() {
  using A = Access;
  static const std::vector<Route> table = {
      {"/healthz", Handler::health, {{"GET", A::open, Body::none}}},
      {"/metrics", Handler::metrics, {{"GET", A::operator_, Body::none, "read the metrics"}}},
      {"/v1", Handler::index, {{"GET", A::principal, Body::none}}},
      {"/v1/openapi.json", Handler::openapi, {{"GET", A::principal, Body::none}}},
      {"/v1/files",
       Handler::files,
       {{"GET", A::operator_, Body::none, "list the data root's files"}}},
      {"/v1/volumes",
       Handler::volumes,
       {{"GET", A::principal, Body::none}, {"POST", A::operator_, Body::json, "load volumes"}}},
      {"/v1/volumes/upload",
       Handler::upload,
       {{"POST", A::operator_, Body::upload, "upload volumes"},
        {"PUT", A::operator_, Body::upload, "upload volumes"}}},
      {"/v1/volumes/{id}",
       Handler::volume,
       {{"GET", A::principal, Body::none}, {"DELETE", A::operator_, Body::none, "delete volumes"}}},
      {"/v1/volumes/{id}/vessels",
       Handler::vessels,
       {{"GET", A::principal, Body::none}, {"POST", A::operator_, Body::json, "change volumes"}}},
      {"/v1/sessions",
       Handler::sessions,
       {{"GET", A::principal, Body::none}, {"POST", A::principal, Body::session}}},
      {"/v1/sessions/{id}",
       Handler::session,
       {{"GET", A::principal, Body::none},
        {"PATCH", A::principal, Body::session},
        {"DELETE", A::principal, Body::none}}},
      {"/v1/sessions/{id}/ws", Handler::stream, {{"GET", A::principal, Body::websocket}}},
      {"/v1/sessions/{id}/mjpeg", Handler::stream, {{"GET", A::principal, Body::mjpeg}}},
      {"/v1/sessions/{id}/runs", Handler::runs, {{"GET", A::principal, Body::none}}},
      {"/v1/sessions/{id}/runs/{run}", Handler::runs, {{"GET", A::principal, Body::none}}},
      {"/v1/sessions/{id}/record", Handler::record, {{"GET", A::principal, Body::none}}},
      {"/v1/records", Handler::records, {{"GET", A::principal, Body::none}}},
      {"/v1/records/{id}", Handler::record, {{"GET", A::principal, Body::none}}},
      {"/v1/records/{id}/rdsr", Handler::rdsr, {{"GET", A::principal, Body::none}}},
      {"/v1/records/{id}/runs/{run}", Handler::record_run, {{"GET", A::principal, Body::none}}},
      {"/v1/render", Handler::render, {{"POST", A::principal, Body::session}}},
  };
  return table;
}

const MethodRule* Route::rule(std::string_view method) const {
  for (const MethodRule& m : methods)
    if (m.method == method) return &m;
  return nullptr;
}

bool Route::open() const {
  return std::all_of(methods.begin(), methods.end(),
                     [](const MethodRule& m) { return m.access == Access::open; });
}

Body Route::stream() const {
  for (const MethodRule& m : methods)
    if (m.body == Body::websocket || m.body == Body::mjpeg) return m.body;
  return Body::none;
}

RouteMatch match_route(const std::string& path) {
  const std::vector<std::string> seg = split_path(path);
  for (const Route& r : routes()) {
    const std::vector<std::string> want = split_path(std::string(r.path));
    if (want.size() != seg.size()) continue;
    RouteMatch m{&r, {}};
    for (std::size_t k = 0; k < seg.size() && m.route; ++k) {
      if (want[k].front() == '{')
        m.params.push_back(seg[k]);
      else if (want[k] != seg[k])
        m.route = nullptr;
    }
    if (m.route) return m;
  }
  return {};
}

bool api_path(const std::string& path) {
  const std::vector<std::string> seg = split_path(path);
  return !seg.empty() && seg[0] == "v1";
}

std::string route_template(const std::string& path) {
  if (path.empty()) return "other";
  if (const RouteMatch m = match_route(path); m.route) return std::string(m.route->path);
  return api_path(path) ? "other" : "static";
}

std::string allowed_methods(const Route& route) {
  std::string out;
  for (const MethodRule& m : route.methods)
    out += (out.empty() ? "" : ", ") + std::string(m.method);
  return out;
}

bool needs_token(const RouteMatch& match, const std::string& path, std::string_view method) {
  if (!match.route) return api_path(path) || method != "GET";
  if (const MethodRule* m = match.route->rule(method)) return m->access != Access::open;
  return !match.route->open();
}

Body body_of(const RouteMatch& match, std::string_view method) {
  const MethodRule* m = match.route ? match.route->rule(method) : nullptr;
  return m ? m->body : Body::none;
}

}  // namespace fluoro::server
