// The network side of fluorod (Boost.Beast): the listener, HTTP/1.1 connections that hand
// REST requests to Server::handle, WebSocket session connections and MJPEG streams. Each
// connection runs on a strand of its own; nothing here waits on the render thread, and the
// render thread never waits on a socket (frames arrive through Subscriber::frame).
#include <array>
#include <deque>
#include <filesystem>
#include <fstream>
#include <optional>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/strand.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <nlohmann/json.hpp>

#include "log.h"
#include "server.h"

namespace fluoro::server {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace asio = boost::asio;
namespace fs = std::filesystem;
using tcp = asio::ip::tcp;

constexpr std::size_t kMaxEvents = 1024;   // events waiting for a slow client beyond this are dropped
constexpr std::size_t kMaxWsMessage = std::size_t(1) << 20;   // larger: Beast closes the socket
constexpr auto kHttpIdle = std::chrono::seconds(60);

// Splits "/v1/sessions/{id}/{what}" into id and what; false when the target is not that shape.
bool session_target(const std::string& path, std::string& id, std::string& what) {
  const std::string prefix = "/v1/sessions/";
  if (path.rfind(prefix, 0) != 0) return false;
  const std::string rest = path.substr(prefix.size());
  const auto slash = rest.find('/');
  if (slash == std::string::npos || slash == 0) return false;
  id = rest.substr(0, slash);
  what = rest.substr(slash + 1);
  return what.find('/') == std::string::npos;
}

std::string state_event(const Session& s) {
  return nlohmann::json{{"type", "state"}, {"session", nlohmann::json::parse(s.describe())}}.dump();
}

// ---------------------------------------------------------------------------------------------
class WsConnection : public Subscriber, public std::enable_shared_from_this<WsConnection> {
 public:
  WsConnection(beast::tcp_stream&& stream, Server& server, std::shared_ptr<Session> session)
      : ws_(std::move(stream)), server_(server), session_(std::move(session)) {}

  void run(http::request<http::string_body> req) {
    beast::get_lowest_layer(ws_).expires_never();
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    ws_.read_message_max(kMaxWsMessage);
    ws_.async_accept(req, [self = shared_from_this()](beast::error_code ec) {
      if (ec) return;
      self->open_ = true;
      self->server_.count_connection(+1);
      self->session_->subscribe(self);
      self->queue_event(state_event(*self->session_));
      self->read();
    });
  }

  void frame(std::shared_ptr<const EncodedFrame> f) override {
    asio::post(ws_.get_executor(), [self = shared_from_this(), f = std::move(f)] {
      if (self->closing_ || !self->open_) return;
      if (self->writing_) {
        // At most two unsent frames: the one being written and the newest.
        if (self->pending_) self->session_->count_dropped();
        self->pending_ = f;
        return;
      }
      self->pending_ = f;
      self->write_next();
    });
  }

  void event(std::string json) override {
    asio::post(ws_.get_executor(), [self = shared_from_this(), j = std::move(json)]() mutable {
      self->queue_event(std::move(j));
    });
  }

  void end(std::string reason) override {
    asio::post(ws_.get_executor(), [self = shared_from_this(), r = std::move(reason)] {
      if (self->closing_) return;
      self->events_.push_back(protocol::closing_event(r));
      self->closing_ = true;
      self->close_reason_ = r;
      self->pending_.reset();
      if (!self->writing_) self->write_next();
    });
  }

 private:
  void queue_event(std::string j) {
    if (closing_ || !open_) return;
    if (events_.size() >= kMaxEvents) events_.pop_front();
    events_.push_back(std::move(j));
    if (!writing_) write_next();
  }

  void read() {
    ws_.async_read(buffer_, [self = shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->gone();
      self->on_message();
      self->read();
    });
  }

  void on_message() {
    const bool text = ws_.got_text();
    std::string msg = beast::buffers_to_string(buffer_.data());
    buffer_.consume(buffer_.size());
    Metrics& m = server_.metrics();
    if (!text) {
      m.control_errors++;
      return queue_event(protocol::error_event(std::nullopt, "bad_request", "",
                                               "control messages are JSON text; binary messages are not accepted"));
    }
    std::optional<std::uint64_t> seq;
    try {
      const protocol::Control c = protocol::parse_control(msg);
      seq = c.seq;
      queue_event(session_->apply(c));
    } catch (const protocol::ProtocolError& e) {
      m.control_errors++;
      // Name the message's seq when it has a readable one, so a client can match the error.
      try {
        auto j = nlohmann::json::parse(msg);
        if (j.is_object() && j.contains("seq") && j["seq"].is_number_unsigned()) seq = j["seq"].get<std::uint64_t>();
      } catch (const nlohmann::json::exception&) {
      }
      queue_event(protocol::error_event(seq, "bad_request", e.field(), e.what()));
    } catch (const ApiError& e) {
      m.control_errors++;
      queue_event(protocol::error_event(seq, to_string(e.code()), e.field(), e.what()));
    }
  }

  void write_next() {
    if (!events_.empty()) {
      writing_ = true;
      ws_.text(true);
      ws_.async_write(asio::buffer(events_.front()), [self = shared_from_this()](beast::error_code ec, std::size_t) {
        self->events_.pop_front();
        if (ec) return self->gone();
        self->write_next();
      });
      return;
    }
    if (pending_) {
      writing_ = true;
      current_ = std::move(pending_);
      pending_.reset();
      ws_.binary(true);
      ws_.async_write(asio::buffer(current_->message), [self = shared_from_this()](beast::error_code ec, std::size_t) {
        self->current_.reset();
        if (ec) return self->gone();
        self->server_.metrics().frames_sent++;
        self->write_next();
      });
      return;
    }
    writing_ = false;
    if (closing_ && open_) {
      writing_ = true;   // nothing more goes out
      ws_.async_close(websocket::close_reason(websocket::close_code::going_away, close_reason_.substr(0, 120)),
                      [self = shared_from_this()](beast::error_code) { self->gone(); });
    }
  }

  void gone() {
    if (!open_) return;
    open_ = false;
    session_->unsubscribe(this);
    server_.count_connection(-1);
    events_.clear();
    pending_.reset();
  }

  websocket::stream<beast::tcp_stream> ws_;
  Server& server_;
  std::shared_ptr<Session> session_;
  beast::flat_buffer buffer_;
  std::deque<std::string> events_;
  std::shared_ptr<const EncodedFrame> pending_, current_;
  bool writing_ = false, closing_ = false, open_ = false;
  std::string close_reason_;
};

// ---------------------------------------------------------------------------------------------
// multipart/x-mixed-replace: a plain <img src=".../mjpeg"> shows it.
class MjpegConnection : public Subscriber, public std::enable_shared_from_this<MjpegConnection> {
 public:
  MjpegConnection(beast::tcp_stream&& stream, Server& server, std::shared_ptr<Session> session)
      : stream_(std::move(stream)), server_(server), session_(std::move(session)) {}

  bool wants_message() const override { return false; }
  bool wants_jpeg() const override { return true; }

  void run() {
    stream_.expires_never();
    head_ =
        "HTTP/1.1 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=fluoroframe\r\n"
        "Cache-Control: no-cache, no-store\r\nConnection: close\r\n\r\n";
    asio::async_write(stream_, asio::buffer(head_), [self = shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->gone();
      self->open_ = true;
      self->server_.count_connection(+1);
      self->session_->subscribe(self);
      self->watch();
    });
  }

  void frame(std::shared_ptr<const EncodedFrame> f) override {
    asio::post(stream_.get_executor(), [self = shared_from_this(), f = std::move(f)] {
      if (!self->open_ || f->jpeg.empty()) return;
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
    asio::post(stream_.get_executor(), [self = shared_from_this()] {
      beast::error_code ec;
      self->stream_.socket().shutdown(tcp::socket::shutdown_both, ec);
      self->gone();
    });
  }

 private:
  // A read that completes only when the client goes away (it sends nothing after the request).
  void watch() {
    stream_.async_read_some(asio::buffer(sink_), [self = shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->gone();
      self->watch();
    });
  }

  void write(std::shared_ptr<const EncodedFrame> f) {
    writing_ = true;
    current_ = std::move(f);
    part_ = "--fluoroframe\r\nContent-Type: image/jpeg\r\nContent-Length: " + std::to_string(current_->jpeg.size()) +
            "\r\n\r\n";
    static const std::string crlf = "\r\n";
    const std::array<asio::const_buffer, 3> bufs{asio::buffer(part_), asio::buffer(current_->jpeg), asio::buffer(crlf)};
    asio::async_write(stream_, bufs, [self = shared_from_this()](beast::error_code ec, std::size_t) {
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

  beast::tcp_stream stream_;
  Server& server_;
  std::shared_ptr<Session> session_;
  std::string head_, part_;
  std::array<char, 256> sink_{};
  std::shared_ptr<const EncodedFrame> pending_, current_;
  bool writing_ = false, open_ = false;
};

// ---------------------------------------------------------------------------------------------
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

class HttpConnection : public std::enable_shared_from_this<HttpConnection> {
 public:
  HttpConnection(tcp::socket&& socket, Server& server) : stream_(std::move(socket)), server_(server) {}

  void run() {
    asio::post(stream_.get_executor(), [self = shared_from_this()] { self->read(); });
  }

 private:
  void read() {
    parser_.emplace();
    // Uploads are the largest bodies; beyond the limit Beast stops with body_limit.
    parser_->body_limit(server_.config().max_upload_bytes);
    stream_.expires_after(kHttpIdle);
    http::async_read(stream_, buffer_, *parser_, [self = shared_from_this()](beast::error_code ec, std::size_t) {
      self->on_read(ec);
    });
  }

  void on_read(beast::error_code ec) {
    if (ec == http::error::body_limit) {
      server_.metrics().http_requests++;
      server_.metrics().http_errors++;
      return respond(error_response(ApiError(ErrorCode::payload_too_large, "body",
                                             "the body exceeds the " +
                                                 std::to_string(server_.config().max_upload_bytes >> 20) +
                                                 " MiB limit (--max-upload-mb)")),
                     11, false);
    }
    if (ec) return close();
    http::request<http::string_body> req = parser_->release();
    const std::string target(req.target());
    const auto q = target.find('?');
    const std::string path = target.substr(0, q);
    const std::string query = q == std::string::npos ? "" : target.substr(q + 1);
    std::string id, what;
    if (session_target(path, id, what) && (what == "ws" || what == "mjpeg")) {
      auto s = server_.session(id);
      if (!s || (what == "ws" && !websocket::is_upgrade(req)) || (what == "mjpeg" && req.method() != http::verb::get)) {
        const ApiError e = !s ? ApiError(ErrorCode::not_found, "id", "no session '" + id + "'")
                              : ApiError(ErrorCode::bad_request, "", what == "ws" ? "expected a WebSocket upgrade"
                                                                                  : "MJPEG streams answer GET");
        server_.metrics().http_requests++;
        server_.metrics().http_errors++;
        return respond(error_response(e), req.version(), req.keep_alive());
      }
      server_.metrics().http_requests++;
      if (what == "ws") return std::make_shared<WsConnection>(std::move(stream_), server_, s)->run(std::move(req));
      return std::make_shared<MjpegConnection>(std::move(stream_), server_, s)->run();
    }
    if (req.method() == http::verb::get && serve_static(path, req.version(), req.keep_alive())) return;
    Request r{std::string(req.method_string()), path, query, std::string(req[http::field::content_type]),
              std::move(req.body())};
    const unsigned version = req.version();
    const bool keep = req.keep_alive();
    server_.handle(r, [self = shared_from_this(), version, keep](Response res) {
      asio::post(self->stream_.get_executor(),
                 [self, version, keep, res = std::move(res)]() mutable { self->respond(std::move(res), version, keep); });
    });
  }

  // The web page (client-demo/web) from --web-root; "/" is its index.html.
  bool serve_static(const std::string& path, unsigned version, bool keep) {
    const std::string& root = server_.config().web_root;
    if (path.rfind("/v1", 0) == 0 || path == "/healthz" || path == "/metrics") return false;
    if (root.empty()) {
      if (path != "/") return false;
      respond({200, "text/html; charset=utf-8",
               "<!doctype html><title>fluorod</title><p>fluorod is running: the API is under "
               "<a href=\"/v1\">/v1</a>, health at <a href=\"/healthz\">/healthz</a>.",
               {}},
              version, keep);
      return true;
    }
    std::error_code ec;
    const fs::path base = fs::canonical(root, ec);
    if (ec) return false;
    const fs::path file = fs::weakly_canonical(base / (path == "/" ? "index.html" : path.substr(1)), ec);
    auto [b, f] = std::mismatch(base.begin(), base.end(), file.begin(), file.end());
    if (ec || b != base.end() || !fs::is_regular_file(file)) return false;
    std::ifstream in(file, std::ios::binary);
    std::string body((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    server_.metrics().http_requests++;
    respond({200, file_type(file), std::move(body), {{"Cache-Control", "no-cache"}}}, version, keep);
    return true;
  }

  void respond(Response r, unsigned version, bool keep) {
    auto res = std::make_shared<http::response<http::string_body>>(http::int_to_status(unsigned(r.status)), version);
    res->set(http::field::server, "fluorod");
    if (!r.body.empty() || r.status != 204) res->set(http::field::content_type, r.content_type);
    for (const auto& [k, v] : r.headers) res->set(k, v);
    res->keep_alive(keep);
    res->body() = std::move(r.body);
    res->prepare_payload();
    stream_.expires_after(kHttpIdle);
    http::async_write(stream_, *res, [self = shared_from_this(), res](beast::error_code ec, std::size_t) {
      if (ec || !res->keep_alive()) return self->close();
      self->read();
    });
  }

  // Shut the sending side, then read and discard what the client still sends until it closes
  // (or 5 s pass): closing with unread data would reset the connection, and a client still
  // writing a refused upload would lose the 413 that explains why.
  void close() {
    beast::error_code ec;
    stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
    stream_.expires_after(std::chrono::seconds(5));
    drain();
  }
  void drain() {
    stream_.async_read_some(asio::buffer(sink_), [self = shared_from_this()](beast::error_code ec, std::size_t) {
      if (!ec) self->drain();
    });
  }

  beast::tcp_stream stream_;
  Server& server_;
  std::array<char, 65536> sink_{};
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::string_body>> parser_;
};

class Listener : public std::enable_shared_from_this<Listener> {
 public:
  Listener(asio::io_context& ioc, Server& server, tcp::endpoint at) : ioc_(ioc), acceptor_(ioc), server_(server) {
    beast::error_code ec;
    acceptor_.open(at.protocol(), ec);
    if (!ec) acceptor_.set_option(asio::socket_base::reuse_address(true), ec);
    if (!ec) acceptor_.bind(at, ec);
    if (!ec) acceptor_.listen(asio::socket_base::max_listen_connections, ec);
    if (ec)
      throw std::runtime_error("cannot listen on " + at.address().to_string() + ":" + std::to_string(at.port()) + ": " +
                               ec.message());
  }
  unsigned short port() const { return acceptor_.local_endpoint().port(); }
  void accept() {
    acceptor_.async_accept(asio::make_strand(ioc_), [self = shared_from_this()](beast::error_code ec, tcp::socket s) {
      if (ec == asio::error::operation_aborted) return;
      if (!ec) {
        // Small writes (events, JPEG frames) go out at once: Nagle's algorithm with delayed
        // ACKs held them back for ~40 ms.
        beast::error_code nd;
        s.set_option(tcp::no_delay(true), nd);
        std::make_shared<HttpConnection>(std::move(s), self->server_)->run();
      }
      self->accept();
    });
  }
  void stop() {
    asio::post(acceptor_.get_executor(), [self = shared_from_this()] {
      beast::error_code ec;
      self->acceptor_.close(ec);
    });
  }

 private:
  asio::io_context& ioc_;
  tcp::acceptor acceptor_;
  Server& server_;
};

}  // namespace

Listening listen(Server& server, asio::io_context& ioc, const std::string& bind, unsigned short port) {
  beast::error_code ec;
  const auto addr = asio::ip::make_address(bind, ec);
  if (ec) throw std::runtime_error("bind address '" + bind + "': " + ec.message());
  auto l = std::make_shared<Listener>(ioc, server, tcp::endpoint(addr, port));
  l->accept();
  return {l->port(), [l] { l->stop(); }};
}

}  // namespace fluoro::server
