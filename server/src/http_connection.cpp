// One HTTP/1.1 connection: the header within --header-timeout-s; the checks every request gets
// (Host, Origin, the token); the body as its route reads it (routes.h: JSON, a session spec, an
// upload streamed to a file); then the answer: Server::handle's, one of the page's files, or
// the connection handed on to a stream route's WebSocket or MJPEG stream.
//
// Sections:
//   Limits .......... header, body and upload limits and times; the page's types (file_type)
//   Reading ......... header, Host, Origin, token, the body its route takes (on_header,
//                     read_upload), a last guard (guarded, fail)
//   Answering ....... a stream handed on, Server::handle, the page's files, the access log
//                     (on_request, serve_static, answered, respond)
//   Closing ......... half-close, then drain what the client still sends (close, drain)
//   Entry point ..... (serve_http)
#include <array>
#include <filesystem>
#include <fstream>
#include <optional>

#include <boost/asio/post.hpp>
#include <boost/beast/http/file_body.hpp>
#include <boost/beast/websocket/rfc6455.hpp>

#include "log.h"
#include "net.h"
#include "routes.h"
#include "routing.h"

namespace fluoro::server::net {
namespace {

namespace fs = std::filesystem;
namespace websocket = beast::websocket;

// ---- Limits ----
constexpr std::size_t kMaxHeaderBytes = std::size_t{16} * 1024;
constexpr auto kBodyTimeout = std::chrono::seconds(30);     // a JSON body, once its header is in
constexpr auto kUploadTimeout = std::chrono::seconds(600);  // an upload's body

const char* file_type(const fs::path& p) {
  const std::string e = p.extension().string();
  if (e == ".html") return "text/html; charset=utf-8";
  if (e == ".js" || e == ".mjs") return "text/javascript; charset=utf-8";
  if (e == ".css") return "text/css; charset=utf-8";
  if (e == ".png") return "image/png";
  if (e == ".svg") return "image/svg+xml";
  if (e == ".json") return "application/json";
  return "application/octet-stream";
}

template <class Stream>
class HttpConnection : public std::enable_shared_from_this<HttpConnection<Stream>> {
 public:
  HttpConnection(Stream&& stream, Server& server, Slot slot, std::string remote)
      : stream_(std::move(stream)),
        server_(server),
        slot_(std::move(slot)),
        remote_(std::move(remote)) {}

  void run() {
    asio::post(stream_.get_executor(), [self = this->shared_from_this()] {
      if constexpr (kTls<Stream>) {  // the TLS handshake within the header's time
        self->lowest().expires_after(self->header_timeout());
        self->stream_.async_handshake(asio::ssl::stream_base::server, [self](beast::error_code ec) {
          if (ec) return;  // not TLS, or a bad client: nothing to answer
          self->read();
        });
      } else {
        self->read();
      }
    });
  }

 private:
  using Header = http::request_parser<http::empty_body>;

  beast::tcp_stream& lowest() { return beast::get_lowest_layer(stream_); }
  std::chrono::steady_clock::duration header_timeout() const {
    return std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(server_.config().header_timeout_s));
  }

  // ---- Reading ----
  // The header first, within --header-timeout-s (a slow or silent client is cut off there),
  // then the body the route allows: 64 KiB of JSON, or an upload streamed to a file.
  void read() {
    header_.emplace();
    header_->header_limit(kMaxHeaderBytes);
    header_->body_limit(server_.config().max_upload_bytes);
    lowest().expires_after(header_timeout());
    http::async_read_header(stream_, buffer_, *header_,
                            [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                              self->guarded([&] { self->on_header(ec); });
                            });
  }

  // A last guard: whatever throws on this connection answers 500 and closes it; the io thread
  // and every other connection go on.
  template <class F>
  void guarded(F f) {
    try {
      f();
    } catch (const std::exception& e) {
      FLUORO_LOG(error, "HTTP connection: " << protocol::printable(e.what(), 400));
      fail(ApiError(ErrorCode::internal, "", "internal error (logged)"));
    } catch (...) {
      FLUORO_LOG(error, "HTTP connection: unknown exception");
      fail(ApiError(ErrorCode::internal, "", "internal error (logged)"));
    }
  }

  // A refusal before the body was read: answered, then the connection closes.
  void fail(const ApiError& e) {
    server_.metrics().http_requests++;
    server_.metrics().http_errors++;
    Response r = error_response(e);
    if (e.code() == ErrorCode::unauthorized) r.headers.emplace_back("WWW-Authenticate", "Bearer");
    respond(std::move(r), 11, false);
  }

  void on_header(beast::error_code ec) {
    started_ = std::chrono::steady_clock::now();
    method_ = "-";  // until the header says (a header over the limit never does)
    path_.clear();
    request_id_ = make_request_id();
    if (remote_.empty()) {
      beast::error_code e;
      const auto at = lowest().socket().remote_endpoint(e);
      if (!e) remote_ = at.address().to_string() + ":" + std::to_string(at.port());
    }
    if (ec == http::error::header_limit)
      return fail(
          ApiError(ErrorCode::bad_request, "",
                   "the request header exceeds " + std::to_string(kMaxHeaderBytes) + " bytes"));
    if (ec == http::error::body_limit) {  // a Content-Length over the upload limit
      const std::string target(header_->get().target());
      path_ = target.substr(0, target.find('?'));  // for the access line and its histogram
      method_ = protocol::printable(std::string(header_->get().method_string()), 16);
      return fail(too_large(server_.config().max_upload_bytes, "--max-upload-mb"));
    }
    if (ec) return close();  // timed out, reset, or not HTTP
    const auto& h = header_->get();
    const std::string target(h.target());
    const auto q = target.find('?');
    path_ = target.substr(0, q);
    query_ = q == std::string::npos ? "" : target.substr(q + 1);
    const std::string method(h.method_string());
    method_ = protocol::printable(method, 16);
    if (const std::string id(h["X-Request-Id"]); valid_request_id(id)) request_id_ = id;
    route_ = match_route(path_);
    const std::string host(h[http::field::host]);
    // DNS rebinding: a page on another name that resolves here. A route open to all (/healthz)
    // skips it: probes call it by an address.
    if (!(route_.route && route_.route->open()) &&
        !host_allowed(host, server_.config().allowed_hosts, server_.loopback_bind()))
      return fail(ApiError(ErrorCode::forbidden, "Host",
                           "Host '" + protocol::printable(host) +
                               "' is not a name of this server (--allowed-host)"));
    // A stream route whatever the method, so that its refusals (404, 405, 400) come from
    // on_request after the same checks an upgrade gets.
    stream_target_ = route_.route && route_.route->stream() != Body::none;
    const bool changes =
        stream_target_ || !(h.method() == http::verb::get || h.method() == http::verb::head ||
                            h.method() == http::verb::options);
    const std::string origin(h[http::field::origin]);
    if (changes && !origin_allowed(origin, host, kTls<Stream> ? "https" : "http",
                                   server_.config().allowed_origins))
      return fail(ApiError(ErrorCode::forbidden, "Origin",
                           "requests from the page at '" + protocol::printable(origin) +
                               "' may not use this server (--allowed-origin)"));
    // Who: the bearer token (the page's WebSocket and <img> cannot set headers: ?token= there).
    std::string token = bearer_token(std::string(h[http::field::authorization]));
    if (token.empty() && stream_target_) {
      const auto q = parse_query(query_);
      if (auto t = q.find("token"); t != q.end()) token = t->second;
    }
    who_.reset();
    if (auto p = server_.authenticate(token))
      who_ = *p;
    else if (needs_token(route_, path_, method))
      return fail(ApiError(
          ErrorCode::unauthorized, "Authorization",
          token.empty()
              ? "this server needs a token: Authorization: Bearer TOKEN (or ?token= on streams)"
              : "the token is not one this server knows"));
    const Body body = body_of(route_, method);
    if (body == Body::upload) return read_upload();
    // A session's spec (and a one-shot render's) may carry its devices
    // (protocol::kMaxDeviceControlBytes, as a devices control); every other JSON body is small.
    const bool spec = body == Body::session;
    const std::size_t limit = spec ? kMaxSessionBody : kMaxJsonBody;
    const char* which = spec ? "session specs" : "JSON routes";
    // The converted parser does not check a declared length again: refuse it here.
    if (const auto n = header_->content_length(); n && *n > limit)
      return fail(too_large(limit, which));
    json_.emplace(std::move(*header_));
    json_->body_limit(limit);
    lowest().expires_after(kBodyTimeout);
    http::async_read(
        stream_, buffer_, *json_,
        [self = this->shared_from_this(), limit, which](beast::error_code ec, std::size_t) {
          self->guarded([&] {
            if (ec == http::error::body_limit) return self->fail(too_large(limit, which));
            if (ec) return self->close();
            auto req = self->json_->release();
            self->on_request(std::move(req), nullptr);
          });
        });
  }

  static ApiError too_large(std::size_t limit, const std::string& why) {
    const std::string size = limit >= (std::size_t(1) << 20) ? std::to_string(limit >> 20) + " MiB"
                                                             : std::to_string(limit >> 10) + " KiB";
    return ApiError(ErrorCode::payload_too_large, "body",
                    "the body exceeds the " + size + " limit (" + why + ")");
  }

  // An upload goes to a file in the registry's private folder as it arrives: never held in
  // memory whole. At most --max-uploads at once.
  void read_upload() {
    upload_slot_ = server_.upload_slot();
    if (!upload_slot_)
      return fail(
          ApiError(ErrorCode::busy, "",
                   std::to_string(server_.config().max_uploads) +
                       " uploads are being received already (--max-uploads); try again shortly"));
    int fd = -1;
    upload_file_ = server_.new_upload_file(fd);
    file_.emplace(std::move(*header_));
    file_->body_limit(server_.config().max_upload_bytes);
    beast::file f;
    f.native_handle(fd);
    beast::error_code ec;
    file_->get().body().reset(std::move(f), ec);
    if (ec)
      return fail(ApiError(ErrorCode::internal, "", "cannot store the upload: " + ec.message()));
    lowest().expires_after(kUploadTimeout);
    http::async_read(
        stream_, buffer_, *file_,
        [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
          self->guarded([&] {
            self->upload_slot_.reset();
            if (ec == http::error::body_limit) {
              self->upload_file_.reset();
              return self->fail(
                  too_large(self->server_.config().max_upload_bytes, "--max-upload-mb"));
            }
            if (ec) {
              self->upload_file_.reset();
              return self->close();
            }
            auto msg = self->file_->release();
            msg.body().close();  // flushed and closed before the loader opens it
            http::request<http::string_body> req(static_cast<http::request_header<>&&>(msg));
            self->on_request(std::move(req), std::move(self->upload_file_));
          });
        });
  }

  // ---- Answering ----
  void on_request(http::request<http::string_body> req, std::shared_ptr<UploadFile> upload) {
    if (stream_target_) {
      const std::string& id = route_.params[0];
      const Principal who = who_ ? *who_ : Principal{};
      auto s = server_.session_for(id, who);
      const std::string method(req.method_string());
      const bool ws = route_.route->stream() == Body::websocket;
      const bool allowed = route_.route->rule(method) != nullptr;
      if (!s || !allowed || (ws && !websocket::is_upgrade(req))) {
        Response r;
        if (!s)
          r = error_response(
              ApiError(ErrorCode::not_found, "id", "no session '" + protocol::printable(id) + "'"));
        else if (!allowed)
          r = method_not_allowed(method, path_, *route_.route);
        else
          r = error_response(ApiError(ErrorCode::bad_request, "", "expected a WebSocket upgrade"));
        server_.metrics().http_requests++;
        server_.metrics().http_errors++;
        return respond(std::move(r), req.version(), req.keep_alive());
      }
      server_.metrics().http_requests++;
      answered(ws ? 101 : 200, s->id());
      if (ws)
        return serve_websocket(std::move(stream_), server_, s, std::move(slot_), std::move(req),
                               request_id_);
      return serve_mjpeg(std::move(stream_), server_, s, std::move(slot_), request_id_);
    }
    if (req.method() == http::verb::get && serve_static(path_, req.version(), req.keep_alive()))
      return;
    Request r{std::string(req.method_string()),
              path_,
              query_,
              std::string(req[http::field::content_type]),
              std::move(req.body()),
              std::move(upload),
              who_ ? *who_ : Principal{}};
    const unsigned version = req.version();
    const bool keep = req.keep_alive();
    server_.handle(r, [self = this->shared_from_this(), version, keep](Response res) {
      asio::post(self->stream_.get_executor(),
                 [self, version, keep, res = std::move(res)]() mutable {
                   self->respond(std::move(res), version, keep);
                 });
    });
  }

  // The web page (client-demo/web) from --web-root; "/" is its index.html. Only a path no
  // route has outside /v1 is one of its files.
  bool serve_static(const std::string& path, unsigned version, bool keep) {
    const std::string& root = server_.config().web_root;
    if (route_template(path) != "static") return false;
    if (root.empty()) {
      if (path != "/") return false;
      respond({200,
               "text/html; charset=utf-8",
               "<!doctype html><title>fluorod</title><p>fluorod is running: the API is under "
               "<a href=\"/v1\">/v1</a>, health at <a href=\"/healthz\">/healthz</a>.",
               {}},
              version, keep);
      return true;
    }
    std::error_code ec;
    const fs::path base = fs::canonical(root, ec);
    if (ec) return false;
    const fs::path file =
        fs::weakly_canonical(base / (path == "/" ? "index.html" : path.substr(1)), ec);
    auto [b, f] = std::mismatch(base.begin(), base.end(), file.begin(), file.end());
    if (ec || b != base.end() || !fs::is_regular_file(file)) return false;
    std::ifstream in(file, std::ios::binary);
    std::string body((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    server_.metrics().http_requests++;
    respond({200, file_type(file), std::move(body), {{"Cache-Control", "no-cache"}}}, version,
            keep);
    return true;
  }

  // Every answer: its request id, its time in the route's histogram and one access-log line
  // (info; debug for the page's files and the probes, which would drown the rest).
  void answered(int status, const std::string& session = "") {
    const double s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count();
    const std::string route = route_template(path_);
    server_.metrics().http_seconds.observe(route, method_label(method_), s);
    LogFields f{session,
                request_id_,
                remote_,
                method_,
                path_.empty() ? "-" : protocol::printable(path_, 200),
                status,
                s * 1e3};
    const std::string line = method_ + " " + f.path + " " + std::to_string(status);
    if (route == "static" || route == "/healthz" || route == "/metrics")
      FLUORO_EVENT(debug, "http_request", f, line);
    else
      FLUORO_EVENT(info, "http_request", f, line);
  }

  void respond(Response r, unsigned version, bool keep) {
    answered(r.status);
    auto res = std::make_shared<http::response<http::string_body>>(
        http::int_to_status(unsigned(r.status)), version);
    res->set(http::field::server, "fluorod");
    res->set("X-Request-Id", request_id_);
    if (!r.body.empty() || r.status != 204) res->set(http::field::content_type, r.content_type);
    for (const auto& [k, v] : r.headers) res->set(k, v);
    res->keep_alive(keep);
    if (method_ == "HEAD") {  // the length GET would have, and no body: the client reads none
      res->content_length(r.body.size());
    } else {
      res->body() = std::move(r.body);
      res->prepare_payload();
    }
    // A large answer (a recorded run) gets 20 s more for every 8 MiB: a slow client keeps
    // getting it, one that reads nothing is still cut off.
    lowest().expires_after(kWriteTimeout * (1 + res->body().size() / (8u << 20)));
    http::async_write(stream_, *res,
                      [self = this->shared_from_this(), res, hold = std::move(r.hold)](
                          beast::error_code ec, std::size_t) {
                        if (ec || !res->keep_alive()) return self->close();
                        self->read();
                      });
  }

  // ---- Closing ----
  // Shut the sending side, then read and discard what the client still sends until it closes
  // (or 5 s pass): closing with unread data would reset the connection, and a client still
  // writing a refused upload would lose the 413 that explains why.
  void close() {
    lowest().expires_after(std::chrono::seconds(5));
    if constexpr (kTls<Stream>) {  // close_notify, then the socket
      stream_.async_shutdown([self = this->shared_from_this()](beast::error_code) {
        beast::error_code ec;
        self->lowest().socket().shutdown(tcp::socket::shutdown_both, ec);
      });
    } else {
      beast::error_code ec;
      lowest().socket().shutdown(tcp::socket::shutdown_send, ec);
      drain();
    }
  }
  void drain() {
    stream_.async_read_some(asio::buffer(sink_),
                            [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                              if (!ec) self->drain();
                            });
  }

  Stream stream_;
  Server& server_;
  Slot slot_;  // this TCP connection's place under the caps (moves on to a stream)
  std::array<char, 65536> sink_{};
  beast::flat_buffer buffer_;
  std::optional<Header> header_;
  std::optional<http::request_parser<http::string_body>> json_;
  std::optional<http::request_parser<http::file_body>> file_;
  Slot upload_slot_;
  std::shared_ptr<UploadFile> upload_file_;
  std::string path_, query_;
  std::string request_id_, method_, remote_;  // for the answer's header and the access log
  std::chrono::steady_clock::time_point started_;
  RouteMatch route_;  // the request's route in the table, from its header
  bool stream_target_ = false;
  std::optional<Principal> who_;
};

}  // namespace

// ---- Entry point ----
template <class Stream>
void serve_http(Stream stream, Server& server, Slot slot, std::string remote) {
  std::make_shared<HttpConnection<Stream>>(std::move(stream), server, std::move(slot),
                                           std::move(remote))
      ->run();
}

template void serve_http(beast::tcp_stream, Server&, Slot, std::string);
template void serve_http(TlsStream, Server&, Slot, std::string);

}  // namespace fluoro::server::net
