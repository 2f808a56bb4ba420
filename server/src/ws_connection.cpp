// A session's WebSocket (docs/PROTOCOL.md): controls in, each parsed whole and applied to the
// session; its events and frames out, one write at a time, events first, at most two frames
// unsent. On the connection's strand (Subscriber's calls post to it).
#include <deque>
#include <optional>

#include <boost/asio/post.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include "fluoro/protocol/json_text.h"

#include "net.h"
#include "session_stream.h"

namespace fluoro::server::net {
namespace {

namespace websocket = beast::websocket;

// Events waiting for a client that reads slowly: beyond this many bytes the oldest are dropped
// (the message being written is held apart and never freed under Asio).
constexpr std::size_t kMaxEventBytes = std::size_t(1) << 20;
constexpr std::size_t kMaxWsMessage = std::size_t(1) << 20;  // larger: Beast closes the socket

std::string state_event(const Session& s) {
  return protocol::dump(
      nlohmann::json{{"type", "state"}, {"session", nlohmann::json::parse(s.describe())}});
}

template <class Stream>
class WsConnection : public SessionStream,
                     public std::enable_shared_from_this<WsConnection<Stream>> {
 public:
  WsConnection(Stream&& stream, Server& server, std::shared_ptr<Session> session, Slot slot)
      : SessionStream(server, std::move(session), std::move(slot)),
        ws_(std::move(stream)),
        write_timer_(ws_.get_executor()) {}

  void run(http::request<http::string_body> req, const std::string& request_id) {
    beast::get_lowest_layer(ws_).expires_never();
    bound_unsent(beast::get_lowest_layer(ws_).socket());
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    ws_.set_option(websocket::stream_base::decorator([request_id](websocket::response_type& res) {
      res.set(http::field::server, "fluorod");
      res.set("X-Request-Id", request_id);
    }));
    ws_.read_message_max(kMaxWsMessage);
    ws_.async_accept(req, [self = this->shared_from_this()](beast::error_code ec) {
      if (ec) return;
      switch (self->join(self)) {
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
    asio::post(ws_.get_executor(), [self = this->shared_from_this(), f = std::move(f)]() mutable {
      if (self->closing_ || !self->open_) return;
      self->keep(std::move(f));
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
      self->latest_.clear();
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
      if (!seq && !text) {
        seq = protocol::device_points_seq(bytes, msg.size());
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
    if (auto f = latest_.take()) {
      writing_ = true;
      out_frame_ = std::move(f);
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
                      self->sent(*self->out_frame_, self->out_frame_->message.size());
                      self->server_.metrics().frames_sent++;
                      self->write_next();
                    });
  }

  Path path() override { return net::path(beast::get_lowest_layer(ws_).socket().native_handle()); }

  void gone() {
    leave();
    events_.clear();  // never the message being written: that is out_text_ / out_frame_
    event_bytes_ = 0;
  }

  websocket::stream<Stream> ws_;
  WriteTimer write_timer_;
  beast::flat_buffer buffer_;
  std::deque<std::string> events_;
  std::size_t event_bytes_ = 0;
  std::string out_text_;
  std::shared_ptr<const EncodedFrame> out_frame_;
  bool writing_ = false, closing_ = false;
  std::string close_reason_;
  std::chrono::steady_clock::time_point window_start_{};
  double window_count_ = 0;
  bool window_warned_ = false;
};

}  // namespace

template <class Stream>
void serve_websocket(Stream stream, Server& server, std::shared_ptr<Session> session, Slot slot,
                     http::request<http::string_body> req, const std::string& request_id) {
  std::make_shared<WsConnection<Stream>>(std::move(stream), server, std::move(session),
                                         std::move(slot))
      ->run(std::move(req), request_id);
}

template void serve_websocket(beast::tcp_stream, Server&, std::shared_ptr<Session>, Slot,
                              http::request<http::string_body>, const std::string&);
template void serve_websocket(TlsStream, Server&, std::shared_ptr<Session>, Slot,
                              http::request<http::string_body>, const std::string&);

}  // namespace fluoro::server::net
