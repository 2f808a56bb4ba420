// The network side of fluorod (Boost.Beast): the listener, HTTP/1.1 connections that hand
// REST requests to Server::handle, WebSocket session connections and MJPEG streams. Each
// connection runs on a strand of its own; nothing here waits on the render thread, and the
// render thread never waits on a socket (frames arrive through Subscriber::frame).
//
// Sections:
//   Limits and helpers ... timeouts, caps, write deadline (kTls, WriteTimer, state_event)
//   WebSocket sessions ... controls in, events and frames out (WsConnection)
//   MJPEG streams ........ JPEG frames for a plain <img> (MjpegConnection)
//   HTTP connections ..... checks, token, bodies, uploads, static (file_type, HttpConnection)
//   Listener ............. accept, backoff, connection caps, TLS or plain (Listener)
//   Entry point .......... bind address, TLS context, first accept (listen)
#include <array>
#include <deque>
#include <filesystem>
#include <fstream>
#include <optional>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/http/file_body.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include "fluoro/protocol/json_text.h"

#include "log.h"
#include "routes.h"
#include "routing.h"
#include "server.h"

namespace fluoro::server {
namespace {

// ---- Limits and helpers ----
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace asio = boost::asio;
namespace fs = std::filesystem;
using tcp = asio::ip::tcp;
using TlsStream = beast::ssl_stream<beast::tcp_stream>;  // --tls-cert: HTTPS and WSS on the port
template <class Stream>
constexpr bool kTls = std::is_same_v<Stream, TlsStream>;

// Events waiting for a client that reads slowly: beyond this many bytes the oldest are dropped
// (the message being written is held apart and never freed under Asio).
constexpr std::size_t kMaxEventBytes = std::size_t(1) << 20;
constexpr std::size_t kMaxWsMessage = std::size_t(1) << 20;  // larger: Beast closes the socket
constexpr std::size_t kMaxHeaderBytes = std::size_t{16} * 1024;
constexpr auto kBodyTimeout = std::chrono::seconds(30);     // a JSON body, once its header is in
constexpr auto kUploadTimeout = std::chrono::seconds(600);  // an upload's body
constexpr auto kWriteTimeout = std::chrono::seconds(20);  // a frame or event a client does not take
constexpr auto kAcceptBackoff = std::chrono::milliseconds(100);

// A write that does not finish in kWriteTimeout closes the socket: a client that never reads
// holds one message and its file descriptor only that long.
class WriteTimer {
 public:
  template <class Executor>
  explicit WriteTimer(Executor ex) : timer_(ex) {}
  template <class Socket>
  void arm(Socket& socket) {
    timer_.expires_after(kWriteTimeout);
    timer_.async_wait([&socket](beast::error_code ec) {
      if (ec) return;
      beast::error_code ignored;
      socket.shutdown(tcp::socket::shutdown_both, ignored);
      socket.close(ignored);
    });
  }
  void disarm() { timer_.cancel(); }

 private:
  asio::steady_timer timer_;
};

std::string state_event(const Session& s) {
  return protocol::dump(
      nlohmann::json{{"type", "state"}, {"session", nlohmann::json::parse(s.describe())}});
}

// ---- WebSocket sessions ----
template <class Stream>
class WsConnection : public Subscriber, public std::enable_shared_from_this<WsConnection<Stream>> {
 public:
  WsConnection(Stream&& stream, Server& server, std::shared_ptr<Session> session, Slot slot)
      : ws_(std::move(stream)),
        server_(server),
        session_(std::move(session)),
        slot_(std::move(slot)),
        write_timer_(ws_.get_executor()) {}

  void run(http::request<http::string_body> req, const std::string& request_id) {
    beast::get_lowest_layer(ws_).expires_never();
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    ws_.set_option(websocket::stream_base::decorator([request_id](websocket::response_type& res) {
      res.set(http::field::server, "fluorod");
      res.set("X-Request-Id", request_id);
    }));
    ws_.read_message_max(kMaxWsMessage);
    ws_.async_accept(req, [self = this->shared_from_this()](beast::error_code ec) {
      if (ec) return;
      self->open_ = true;
      self->server_.count_connection(+1);
      switch (self->session_->subscribe(self)) {
        case Session::Join::ok:
          self->queue_event(state_event(*self->session_));
          self->read();
          return;
        case Session::Join::ended:  // it ended while this socket was being accepted
          return self->end("the session has ended");
        case Session::Join::full:
          self->queue_event(error_event(ApiError(
              ErrorCode::busy, "",
              "this session has " + std::to_string(self->server_.config().max_session_connections) +
                  " connections already (--max-session-connections)")));
          return self->end("too many connections to this session");
      }
    });
  }

  void frame(std::shared_ptr<const EncodedFrame> f) override {
    asio::post(ws_.get_executor(), [self = this->shared_from_this(), f = std::move(f)] {
      if (self->closing_ || !self->open_) return;
      // Two encoder threads may hand over frames k + 1 and k in that order (Viewers::deliver
      // calls out unlocked): the older one is dropped, never sent after the newer.
      if (f->number <= self->newest_) return self->session_->count_dropped();
      self->newest_ = f->number;
      // At most two unsent frames: the one being written and the newest.
      if (self->pending_) self->session_->count_dropped();
      self->pending_ = f;
      if (!self->writing_) self->write_next();
    });
  }

  void event(std::string json) override {
    asio::post(ws_.get_executor(),
               [self = this->shared_from_this(), j = std::move(json)]() mutable {
                 self->queue_event(std::move(j));
               });
  }

  void end(std::string reason) override {
    asio::post(ws_.get_executor(), [self = this->shared_from_this(), r = std::move(reason)] {
      if (self->closing_ || !self->open_) return;
      self->push_event(protocol::closing_event(r));
      self->closing_ = true;
      self->close_reason_ = r;
      self->pending_.reset();
      if (!self->writing_) self->write_next();
    });
  }

 private:
  void queue_event(std::string j) {
    if (closing_ || !open_) return;
    push_event(std::move(j));
    if (!writing_) write_next();
  }
  // Bounded by bytes: the oldest waiting events make room (a client that does not read loses
  // them, not the server's memory).
  void push_event(std::string j) {
    if (j.size() > kMaxEventBytes) return;
    while (!events_.empty() && event_bytes_ + j.size() > kMaxEventBytes) {
      event_bytes_ -= events_.front().size();
      events_.pop_front();
    }
    event_bytes_ += j.size();
    events_.push_back(std::move(j));
  }

  void read() {
    ws_.async_read(buffer_, [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->gone();
      try {
        self->on_message();
      } catch (...) {  // a last guard: a bug answers an error event, the connection stays
        self->queue_event(error_event(api_error(
            std::current_exception(), "session " + self->session_->id() + ": control failed")));
      }
      self->read();
    });
  }

  // Per-connection rate: past --max-controls-per-s in a second, messages are dropped, with one
  // error event for the second (they coalesce anyway: only the latest pose is rendered).
  bool over_rate() {
    const auto now = std::chrono::steady_clock::now();
    if (now - window_start_ >= std::chrono::seconds(1)) {
      window_start_ = now;
      window_count_ = 0;
      window_warned_ = false;
    }
    if (++window_count_ <= server_.config().max_controls_per_s) return false;
    server_.metrics().control_errors++;
    if (!window_warned_) {
      window_warned_ = true;
      queue_event(error_event(
          ApiError(ErrorCode::busy, "",
                   "over " + std::to_string(int(server_.config().max_controls_per_s)) +
                       " control messages in a second: the rest of this second's are dropped")));
    }
    return true;
  }

  void on_message() {
    const bool text = ws_.got_text();
    std::string msg = beast::buffers_to_string(buffer_.data());
    buffer_.consume(buffer_.size());
    if (over_rate()) return;
    Metrics& m = server_.metrics();
    const auto* bytes = reinterpret_cast<const std::uint8_t*>(msg.data());
    std::optional<std::uint64_t> seq;
    try {
      // Text is JSON; binary is the FLDP point update (docs/PROTOCOL.md): one apply path.
      const protocol::Control c =
          text ? protocol::parse_control(msg) : protocol::parse_device_points(bytes, msg.size());
      seq = c.seq;
      queue_event(session_->apply(c));
    } catch (...) {
      m.control_errors++;
      // Name the message's seq when it has a readable one, so a client can match the error.
      if (!seq && !text && msg.size() >= 16 && msg.compare(0, 4, "FLDP") == 0) {
        std::uint64_t v = 0;
        for (int k = 7; k >= 0; --k) v = v << 8 | bytes[8 + k];  // little-endian
        seq = v;
      } else if (!seq && text) {
        try {
          auto j = nlohmann::json::parse(msg);
          if (j.is_object() && j.contains("seq") && j["seq"].is_number_unsigned())
            seq = j["seq"].get<std::uint64_t>();
        } catch (const nlohmann::json::exception&) {
        }
      }
      queue_event(error_event(
          api_error(std::current_exception(), "session " + session_->id() + ": control"), seq));
    }
  }

  // What goes out next: events first, then the newest frame. The message being written lives
  // in out_text_ or out_frame_ until its write completes; the queue is free to change meanwhile.
  void write_next() {
    writing_ = false;
    out_frame_.reset();
    if (!open_) return;
    if (!events_.empty()) {
      writing_ = true;
      out_text_ = std::move(events_.front());
      events_.pop_front();
      event_bytes_ -= out_text_.size();
      ws_.text(true);
      write_timer_.arm(beast::get_lowest_layer(ws_).socket());
      ws_.async_write(asio::buffer(out_text_),
                      [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                        self->write_timer_.disarm();
                        if (ec) return self->gone();
                        self->write_next();
                      });
      return;
    }
    if (pending_) {
      writing_ = true;
      out_frame_ = std::move(pending_);
      pending_.reset();
      write_frame(0);
      return;
    }
    if (closing_) {
      writing_ = true;  // nothing more goes out
      write_timer_.arm(beast::get_lowest_layer(ws_).socket());
      ws_.async_close(websocket::close_reason(websocket::close_code::going_away,
                                              protocol::printable(close_reason_, 120)),
                      [self = this->shared_from_this()](beast::error_code) {
                        self->write_timer_.disarm();
                        self->gone();
                      });
    }
  }

  // The binary frame message of out_frame_, after its own events from the k-th on.
  void write_frame(std::size_t k) {
    if (k < out_frame_->events.size()) {
      ws_.text(true);
      write_timer_.arm(beast::get_lowest_layer(ws_).socket());
      ws_.async_write(asio::buffer(out_frame_->events[k]),
                      [self = this->shared_from_this(), k](beast::error_code ec, std::size_t) {
                        self->write_timer_.disarm();
                        if (ec) return self->gone();
                        self->write_frame(k + 1);
                      });
      return;
    }
    ws_.binary(true);
    write_timer_.arm(beast::get_lowest_layer(ws_).socket());
    ws_.async_write(asio::buffer(out_frame_->message),
                    [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                      self->write_timer_.disarm();
                      if (ec) return self->gone();
                      self->server_.metrics().frames_sent++;
                      self->write_next();
                    });
  }

  void gone() {
    if (!open_) return;
    open_ = false;
    session_->unsubscribe(this);
    server_.count_connection(-1);
    events_.clear();  // never the message being written: that is out_text_ / out_frame_
    event_bytes_ = 0;
    pending_.reset();
  }

  websocket::stream<Stream> ws_;
  Server& server_;
  std::shared_ptr<Session> session_;
  Slot slot_;
  WriteTimer write_timer_;
  beast::flat_buffer buffer_;
  std::deque<std::string> events_;
  std::size_t event_bytes_ = 0;
  std::string out_text_;
  std::shared_ptr<const EncodedFrame> pending_, out_frame_;
  std::uint64_t newest_ = 0;  // the newest frame number taken (strand)
  bool writing_ = false, closing_ = false, open_ = false;
  std::string close_reason_;
  std::chrono::steady_clock::time_point window_start_{};
  double window_count_ = 0;
  bool window_warned_ = false;
};

// ---- MJPEG streams ----
// multipart/x-mixed-replace: a plain <img src=".../mjpeg"> shows it.
template <class Stream>
class MjpegConnection : public Subscriber,
                        public std::enable_shared_from_this<MjpegConnection<Stream>> {
 public:
  MjpegConnection(Stream&& stream, Server& server, std::shared_ptr<Session> session, Slot slot)
      : stream_(std::move(stream)),
        server_(server),
        session_(std::move(session)),
        slot_(std::move(slot)),
        write_timer_(stream_.get_executor()) {}

  bool wants_message() const override { return false; }
  bool wants_jpeg() const override { return true; }

  void run(const std::string& request_id) {
    beast::get_lowest_layer(stream_).expires_never();
    head_ =
        "HTTP/1.1 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=fluoroframe\r\n"
        "Cache-Control: no-cache, no-store\r\nX-Request-Id: " +
        request_id + "\r\nConnection: close\r\n\r\n";
    write_timer_.arm(beast::get_lowest_layer(stream_).socket());
    asio::async_write(stream_, asio::buffer(head_),
                      [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                        self->write_timer_.disarm();
                        if (ec) return;
                        self->open_ = true;
                        self->server_.count_connection(+1);
                        if (self->session_->subscribe(self) != Session::Join::ok)
                          return self->end("");  // ended, or full
                        self->watch();
                      });
  }

  void frame(std::shared_ptr<const EncodedFrame> f) override {
    asio::post(stream_.get_executor(), [self = this->shared_from_this(), f = std::move(f)] {
      if (!self->open_ || f->jpeg.empty()) return;
      if (f->number <= self->newest_) return self->session_->count_dropped();  // as on the WS
      self->newest_ = f->number;
      if (self->writing_) {
        if (self->pending_) self->session_->count_dropped();
        self->pending_ = f;
        return;
      }
      self->write(f);
    });
  }
  void event(std::string) override {}
  void end(std::string) override {
    asio::post(stream_.get_executor(), [self = this->shared_from_this()] {
      beast::error_code ec;
      beast::get_lowest_layer(self->stream_).socket().shutdown(tcp::socket::shutdown_both, ec);
      self->gone();
    });
  }

 private:
  // A read that completes only when the client goes away (it sends nothing after the request).
  void watch() {
    stream_.async_read_some(asio::buffer(sink_),
                            [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                              if (ec) return self->gone();
                              self->watch();
                            });
  }

  void write(std::shared_ptr<const EncodedFrame> f) {
    writing_ = true;
    current_ = std::move(f);
    part_ = "--fluoroframe\r\nContent-Type: image/jpeg\r\nContent-Length: " +
            std::to_string(current_->jpeg.size()) + "\r\n\r\n";
    static const std::string crlf = "\r\n";
    const std::array<asio::const_buffer, 3> bufs{asio::buffer(part_), asio::buffer(current_->jpeg),
                                                 asio::buffer(crlf)};
    write_timer_.arm(beast::get_lowest_layer(stream_).socket());
    asio::async_write(stream_, bufs,
                      [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                        self->write_timer_.disarm();
                        self->writing_ = false;
                        self->current_.reset();
                        if (ec) return self->gone();
                        self->server_.metrics().frames_sent++;
                        if (self->pending_) {
                          auto next = std::move(self->pending_);
                          self->pending_.reset();
                          self->write(std::move(next));
                        }
                      });
  }

  void gone() {
    if (!open_) return;
    open_ = false;
    session_->unsubscribe(this);
    server_.count_connection(-1);
    pending_.reset();
  }

  Stream stream_;
  Server& server_;
  std::shared_ptr<Session> session_;
  Slot slot_;
  WriteTimer write_timer_;
  std::string head_, part_;
  std::array<char, 256> sink_{};
  std::shared_ptr<const EncodedFrame> pending_, current_;
  std::uint64_t newest_ = 0;  // the newest frame number taken (strand)
  bool writing_ = false, open_ = false;
};

// ---- HTTP connections ----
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
  HttpConnection(Stream&& stream, Server& server, Slot slot)
      : stream_(std::move(stream)), server_(server), slot_(std::move(slot)) {}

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
        return std::make_shared<WsConnection<Stream>>(std::move(stream_), server_, s,
                                                      std::move(slot_))
            ->run(std::move(req), request_id_);
      return std::make_shared<MjpegConnection<Stream>>(std::move(stream_), server_, s,
                                                       std::move(slot_))
          ->run(request_id_);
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

// ---- Listener ----
class Listener : public std::enable_shared_from_this<Listener> {
 public:
  Listener(asio::io_context& ioc, Server& server, const tcp::endpoint& at,
           std::shared_ptr<asio::ssl::context> tls)
      : ioc_(ioc), acceptor_(ioc), server_(server), backoff_(ioc), tls_(std::move(tls)) {
    beast::error_code ec;
    acceptor_.open(at.protocol(), ec);
    if (!ec) acceptor_.set_option(asio::socket_base::reuse_address(true), ec);
    if (!ec) acceptor_.bind(at, ec);
    if (!ec) acceptor_.listen(asio::socket_base::max_listen_connections, ec);
    if (ec)
      throw std::runtime_error("cannot listen on " + at.address().to_string() + ":" +
                               std::to_string(at.port()) + ": " + ec.message());
  }
  unsigned short port() const { return acceptor_.local_endpoint().port(); }
  void accept() {
    acceptor_.async_accept(
        asio::make_strand(ioc_), [self = shared_from_this()](beast::error_code ec, tcp::socket s) {
          if (ec == asio::error::operation_aborted) return;
          if (ec) {
            // Out of file descriptors (EMFILE/ENFILE) or another failure: wait before the next
            // accept instead of spinning on the same error.
            if (!self->warned_)
              FLUORO_LOG(warn, "accept failed: " << ec.message() << "; backing off");
            self->warned_ = true;
            self->backoff_.expires_after(kAcceptBackoff);
            self->backoff_.async_wait([self](beast::error_code e) {
              if (!e) self->accept();
            });
            return;
          }
          self->warned_ = false;
          self->admit(std::move(s));
          self->accept();
        });
  }
  void stop() {
    asio::post(acceptor_.get_executor(), [self = shared_from_this()] {
      beast::error_code ec;
      self->acceptor_.close(ec);
      self->backoff_.cancel();
    });
  }

 private:
  void admit(tcp::socket s) {
    beast::error_code ec;
    const auto remote = s.remote_endpoint(ec);
    if (ec) return;
    Slot slot = server_.admit_connection(remote.address().to_string());
    if (!slot) {
      // Over a connection cap: one short answer (before any request is read: the id is the
      // server's), then the socket closes.
      static const std::string body = error_body(
          ApiError(ErrorCode::busy, "",
                   "too many connections (--max-connections, --max-connections-per-ip)"));
      LogFields f;
      f.request_id = make_request_id();
      f.remote = remote.address().to_string() + ":" + std::to_string(remote.port());
      f.status = 503;
      FLUORO_EVENT(debug, "http_request", f, "connection refused: over a connection cap");
      const std::string& id = f.request_id;
      auto busy = std::make_shared<std::string>(
          "HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\nX-Request-Id: " +
          id + "\r\nConnection: close\r\nContent-Length: " + std::to_string(body.size()) +
          "\r\n\r\n" + body);
      auto sock = std::make_shared<tcp::socket>(std::move(s));
      asio::async_write(*sock, asio::buffer(*busy), [sock, busy](beast::error_code, std::size_t) {
        beast::error_code e;
        sock->shutdown(tcp::socket::shutdown_both, e);
      });
      return;
    }
    // Small writes (events, JPEG frames) go out at once: Nagle's algorithm with delayed ACKs
    // held them back for ~40 ms.
    s.set_option(tcp::no_delay(true), ec);
    if (tls_)
      std::make_shared<HttpConnection<TlsStream>>(TlsStream(beast::tcp_stream(std::move(s)), *tls_),
                                                  server_, std::move(slot))
          ->run();
    else
      std::make_shared<HttpConnection<beast::tcp_stream>>(beast::tcp_stream(std::move(s)), server_,
                                                          std::move(slot))
          ->run();
  }

  asio::io_context& ioc_;
  tcp::acceptor acceptor_;
  Server& server_;
  asio::steady_timer backoff_;
  bool warned_ = false;
  std::shared_ptr<asio::ssl::context> tls_;  // null: plain HTTP
};

}  // namespace

// ---- Entry point ----
Listening listen(Server& server, asio::io_context& ioc, const std::string& bind,
                 unsigned short port) {
  beast::error_code ec;
  const auto addr = asio::ip::make_address(bind, ec);
  if (ec) throw std::runtime_error("bind address '" + bind + "': " + ec.message());
  std::shared_ptr<asio::ssl::context> tls;
  const Config& c = server.config();
  if (!c.tls_cert.empty() || !c.tls_key.empty()) {
    if (c.tls_cert.empty() || c.tls_key.empty())
      throw std::runtime_error("TLS needs both --tls-cert and --tls-key");
    tls = std::make_shared<asio::ssl::context>(asio::ssl::context::tls_server);
    tls->set_options(asio::ssl::context::default_workarounds | asio::ssl::context::no_sslv2 |
                     asio::ssl::context::no_sslv3 | asio::ssl::context::no_tlsv1 |
                     asio::ssl::context::no_tlsv1_1 | asio::ssl::context::single_dh_use);
    try {
      tls->use_certificate_chain_file(c.tls_cert);
    } catch (const std::exception& e) {
      throw std::runtime_error("tls-cert " + c.tls_cert + ": " + e.what());
    }
    try {
      tls->use_private_key_file(c.tls_key, asio::ssl::context::pem);
    } catch (const std::exception& e) {
      throw std::runtime_error("tls-key " + c.tls_key + ": " + e.what());
    }
  }
  auto l = std::make_shared<Listener>(ioc, server, tcp::endpoint(addr, port), tls);
  l->accept();
  return {l->port(), [l] { l->stop(); }};
}

}  // namespace fluoro::server
