// The session client (SessionClient): creates a session, keeps its WebSocket open (plain TCP or
// TLS) on a thread of its own, sends controls, hands frames and events on, and recreates a lost
// session. Its HTTP and TLS are client_http.cpp's; what it receives goes to the wire log
// (client_wire_log.cpp).
//
// Sections:
//   WebSocket ........ plain or TLS behind one interface (AnyWebSocket, WebSocketOf)
//   Session .......... the socket's thread, writes, settings and recreation (SessionClient::Impl)
//   SessionClient .... the public API over the Impl (and steady_seconds)
#include "fluoro/protocol/client.h"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <chrono>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <thread>

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <nlohmann/json.hpp>

#include "client_transport.h"
#include "fluoro/protocol/json_text.h"

namespace fluoro::protocol {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace asio = boost::asio;
using tcp = asio::ip::tcp;
using detail::HostPort;
using detail::parse_base;
using detail::reply_of;
using detail::throw_refusal;
using detail::tls_context;
using detail::tls_handshake;
using detail::TlsStream;
using detail::wire_event;
using detail::wire_frame;
using detail::wire_http;
using nlohmann::json;

// ---- WebSocket ----
// The session's WebSocket over plain TCP or TLS, behind one interface for the Impl.
class AnyWebSocket {
 public:
  using Handler = std::function<void(beast::error_code, std::size_t)>;
  virtual ~AnyWebSocket() = default;
  virtual beast::tcp_stream& lowest() = 0;
  virtual void handshake(const std::string& host, const std::string& target,
                         const std::string& token) = 0;
  virtual void async_read(beast::flat_buffer& b, Handler h) = 0;
  virtual bool got_text() const = 0;
  virtual void async_write(asio::const_buffer b, bool binary, Handler h) = 0;
  virtual void async_close(std::function<void(beast::error_code)> h) = 0;
};

template <class Stream>
class WebSocketOf : public AnyWebSocket {
 public:
  template <class... Args>
  explicit WebSocketOf(Args&&... args) : ws_(std::forward<Args>(args)...) {}
  beast::tcp_stream& lowest() override { return beast::get_lowest_layer(ws_); }
  void handshake(const std::string& host, const std::string& target,
                 const std::string& token) override {
    if constexpr (std::is_same_v<Stream, TlsStream>)
      tls_handshake(ws_.next_layer(), host.substr(0, host.rfind(':')));
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::client));
    ws_.read_message_max(std::size_t(256) << 20);
    if (!token.empty())
      ws_.set_option(websocket::stream_base::decorator([token](websocket::request_type& r) {
        r.set(http::field::authorization, "Bearer " + token);
      }));
    websocket::response_type res;
    try {
      ws_.handshake(res, host, target);
    } catch (const beast::system_error& e) {
      // A refused upgrade has an answer (and its error body) to record; a reset or a timeout
      // has none, and res is then only a default 200.
      if (e.code() == websocket::error::upgrade_declined)
        wire_http("GET", target, reply_of(std::move(res)));
      throw;
    }
    wire_http("GET", target, reply_of(std::move(res)));  // the 101
  }
  void async_read(beast::flat_buffer& b, Handler h) override { ws_.async_read(b, std::move(h)); }
  bool got_text() const override { return ws_.got_text(); }
  void async_write(asio::const_buffer b, bool binary, Handler h) override {
    ws_.binary(binary);
    ws_.async_write(b, std::move(h));
  }
  void async_close(std::function<void(beast::error_code)> h) override {
    ws_.async_close(websocket::close_code::normal, std::move(h));
  }

 private:
  websocket::stream<Stream> ws_;
};

// ---- Session ----
// A point update as a change of the spec a session is recreated with: its device's points.
std::function<void(SessionSpec&)> moved(const DevicePoints& p) {
  return [p](SessionSpec& s) {
    if (!s.devices) return;
    for (Device& d : *s.devices)
      if (d.id == p.id) d.points = p.points;
  };
}

}  // namespace

struct SessionClient::Impl {
  std::string base_url, id, created_json;
  Handlers handlers;
  asio::io_context ioc;
  std::unique_ptr<AnyWebSocket> ws;
  std::vector<std::unique_ptr<AnyWebSocket>> retired;
  std::shared_ptr<asio::ssl::context> tls;  // https:// base URLs
  int generation = 0;                       // of ws: completions of a retired stream are ignored
  struct Outgoing {
    std::string bytes;
    bool binary = false;  // an FLDP point update; text otherwise
  };
  std::vector<std::deque<Outgoing>> retired_queues;
  beast::flat_buffer buffer;
  std::thread thread;

  std::mutex mutex;  // guards seq, sent and the write queue's producer side
  std::uint64_t next_seq = 1;
  std::map<std::uint64_t, double> sent;  // seq -> send time, until a frame reflects it
  std::uint64_t last_reflected = 0;
  std::deque<Outgoing> queue;  // on the io thread only
  bool writing = false;
  std::atomic<bool> open{false};
  bool close_reported = false;
  SessionClient::Options options;
  SessionSpec spec;    // the settings to recreate the session with: those acknowledged (mutex)
  std::string record;  // the session's record id (io thread): a recreated session continues it
  // Settings sent and not yet answered, by seq: an ack merges one into spec, an error drops it
  // (a refused setting would make every recreation fail). The server answers in order but not
  // always (a control over --max-controls-per-s is dropped unparsed; a slow reader loses old
  // events): an answer to seq N settles every earlier one as applied first, so the map stays
  // bounded and a newer setting is never undone by an older. Those unanswered when the socket
  // is lost join spec then (mutex).
  // Each entry is how its control changes the spec: a setting merges its patch, a point update
  // moves its device (JSON device_points or FLDP alike).
  std::map<std::uint64_t, std::function<void(SessionSpec&)>> pending;
  std::atomic<bool> closing{false};  // close() was called: an end is not a loss

  // Connects and upgrades to the session's WebSocket (blocking). Throws std::runtime_error.
  void open_socket() {
    const HostPort hp = parse_base(base_url);
    const std::string sid = current_id();
    // A lost stream may still have a write pending: keep it until the client goes.
    if (ws) retired.push_back(std::move(ws));
    ++generation;
    if (hp.tls) {
      if (!tls) tls = tls_context();
      ws = std::make_unique<WebSocketOf<TlsStream>>(ioc, *tls);
    } else {
      ws = std::make_unique<WebSocketOf<beast::tcp_stream>>(ioc);
    }
    try {
      tcp::resolver resolver(ioc);
      ws->lowest().expires_after(std::chrono::seconds(10));
      ws->lowest().connect(resolver.resolve(hp.host, hp.port));
      // Controls are small and frequent: without this, Nagle's algorithm and delayed ACKs
      // hold each one back by up to ~40 ms (measured: a flat 33 ms pose-to-frame median).
      ws->lowest().socket().set_option(tcp::no_delay(true));
      ws->handshake(hp.host + ":" + hp.port, "/v1/sessions/" + sid + "/ws", options.token);
      ws->lowest().expires_never();
    } catch (const beast::system_error& e) {
      throw std::runtime_error("WebSocket to session " + sid + " at " + base_url + ": " +
                               e.code().message());
    }
    open = true;
  }

  void connect() {
    open_socket();
    read();
    thread = std::thread([this] { ioc.run(); });
  }

  std::string current_id() {
    std::lock_guard lock(mutex);
    return id;
  }

  void settle(std::uint64_t seq, const std::string& how) {
    std::lock_guard lock(mutex);
    auto it = pending.begin();
    for (; it != pending.end() && it->first < seq; it = pending.erase(it))
      it->second(spec);  // unanswered: the client meant it
    if (it == pending.end() || it->first != seq) return;
    if (how == "ack") it->second(spec);
    pending.erase(it);
  }

  // POST /v1/sessions with the current settings; returns the reply. Throws.
  void create() {
    std::string body;
    {
      std::lock_guard lock(mutex);
      for (auto& [seq, change] : pending) change(spec);
      pending.clear();
      body = to_json(spec);
    }
    // A session recreated continues the lost one's record, when a database shared by the nodes
    // kept it (a fresh session otherwise).
    const bool plain = !record.empty() && record.size() <= 128 &&
                       std::all_of(record.begin(), record.end(), [](char c) {
                         return std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_';
                       });  // fluorod's ids need no escaping; anything else is not continued
    const std::string target = plain ? "/v1/sessions?continues=" + record : "/v1/sessions";
    const HttpReply r =
        http_request(base_url, "POST", target, body, "application/json", 30.0, options.token);
    if (r.status != 201) throw_refusal(r, "create session");
    std::string new_id, new_record;
    try {
      const json reply = json::parse(r.body);
      new_id = reply.at("id").get<std::string>();
      new_record = reply.value("record_id", new_id);
    } catch (const json::exception& e) {
      throw std::runtime_error(std::string("create session: reply has no id: ") + e.what());
    }
    std::lock_guard lock(mutex);
    id = new_id;
    record = new_record;
    created_json = r.body;
  }

  // The session or its node is gone: create it again (through the same URL, so a proxy picks a
  // live node) with the settings and pose last sent, and reopen the socket. On the io thread.
  bool recreate(const std::string& why) {
    const std::string old = current_id();
    const double until = steady_seconds() + options.give_up_s;
    std::string last_error;
    while (!closing && steady_seconds() < until) {
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
      try {
        create();
      } catch (const std::exception& ex) {
        last_error = ex.what();
        continue;
      }
      try {
        open_socket();
      } catch (const std::exception& ex) {
        // Not left to the idle reaper: the next try creates another.
        last_error = ex.what();
        try {
          http_request(base_url, "DELETE", "/v1/sessions/" + current_id(), "", "application/json",
                       5.0, options.token);
        } catch (const std::exception&) {  // best effort: the node may be the one that is gone
        }
        continue;
      }
      try {
        writing = false;
        retired_queues.push_back(std::move(queue));  // a retired write may still point into it
        queue = {};
        Event e;
        e.type = "recreated";
        e.message = "session " + old + " was lost (" + why + "); recreated as " + current_id();
        e.json = dump(json{
            {"type", "recreated"}, {"message", e.message}, {"id", current_id()}, {"was", old}});
        if (handlers.on_event) handlers.on_event(e);
        read();
        return true;
      } catch (const std::exception& ex) {
        last_error = ex.what();
      }
    }
    closed_for_good(why +
                    "; recreating it failed: " + (last_error.empty() ? "closed" : last_error));
    return false;
  }

  void read() {
    ws->async_read(buffer, [this](beast::error_code ec, std::size_t) {
      if (ec) return closed(ec == websocket::error::closed ? "closed by the server" : ec.message());
      const double now = steady_seconds();
      const auto data = buffer.cdata();
      if (ws->got_text()) {
        const std::string text(static_cast<const char*>(data.data()), data.size());
        buffer.consume(buffer.size());
        wire_event(current_id(), text);
        std::optional<Event> e;
        try {
          e = parse_event(text);
        } catch (const ProtocolError&) {  // not an event: ignored, the stream goes on
        }
        if (e && e->seq && (e->type == "ack" || e->type == "error")) settle(*e->seq, e->type);
        if (e && handlers.on_event) handlers.on_event(*e);
      } else {
        ReceivedFrame f;
        const auto* p = static_cast<const std::uint8_t*>(data.data());
        try {
          f.header = decode_frame_header(p, data.size());
          wire_frame(current_id(), f.header, data.size());
        } catch (const ProtocolError& e) {
          buffer.consume(buffer.size());
          return closed(std::string("bad frame: ") + e.what());
        }
        f.payload.assign(p + FrameHeader::kSize, p + data.size());
        buffer.consume(buffer.size());
        f.received_s = now;
        {
          std::lock_guard lock(mutex);
          if (f.header.last_seq > last_reflected) {
            last_reflected = f.header.last_seq;
            if (auto it = sent.find(f.header.last_seq); it != sent.end())
              f.latency_ms = (now - it->second) * 1e3;
            sent.erase(sent.begin(), sent.upper_bound(f.header.last_seq));
          }
        }
        if (handlers.on_frame) handlers.on_frame(f);
      }
      read();
    });
  }

  void closed(const std::string& reason) {
    open = false;
    if (options.recreate && !closing) {
      recreate(reason);
      return;
    }
    closed_for_good(reason);
  }

  void closed_for_good(const std::string& reason) {
    open = false;
    if (!close_reported && handlers.on_close) handlers.on_close(reason);
    close_reported = true;
  }

  void enqueue(std::string bytes, bool binary = false) {
    asio::post(ioc, [this, t = Outgoing{std::move(bytes), binary}]() mutable {
      queue.push_back(std::move(t));
      if (!writing) write_next();
    });
  }

  void write_next() {
    if (queue.empty() || !open) {
      writing = false;
      return;
    }
    writing = true;
    ws->async_write(asio::buffer(queue.front().bytes), queue.front().binary,
                    [this, gen = generation](beast::error_code ec, std::size_t) {
                      if (gen != generation) return;
                      queue.pop_front();
                      if (ec) {
                        writing = false;
                        return;
                      }
                      write_next();
                    });
  }

  void shutdown() {
    if (!thread.joinable()) return;
    closing = true;
    asio::post(ioc, [this] {
      if (!open) return ioc.stop();
      ws->async_close([this](beast::error_code) {
        open = false;
        beast::error_code ec;
        ws->lowest().socket().close(ec);
      });
    });
    // The close handshake is short; a server that does not answer is cut off.
    std::thread guard([this] {
      for (int i = 0; i < 50 && !ioc.stopped(); ++i)
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
      ioc.stop();
    });
    thread.join();
    guard.join();
  }
};

// ---- SessionClient ----
SessionClient::SessionClient(std::string base_url, const SessionSpec& spec, Handlers handlers,
                             Options options)
    : impl_(std::make_unique<Impl>()) {
  impl_->base_url = std::move(base_url);
  impl_->handlers = std::move(handlers);
  impl_->options = std::move(options);
  impl_->spec = spec;
  impl_->create();
  impl_->connect();
}

SessionClient::SessionClient(std::string base_url, std::string session_id, Handlers handlers,
                             std::string token)
    : impl_(std::make_unique<Impl>()) {
  impl_->base_url = std::move(base_url);
  impl_->options.token = std::move(token);
  impl_->id = std::move(session_id);
  impl_->handlers = std::move(handlers);
  impl_->connect();
}

SessionClient::~SessionClient() { impl_->shutdown(); }

std::string SessionClient::session_id() const { return impl_->current_id(); }
std::string SessionClient::session_json() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->created_json;
}
bool SessionClient::connected() const { return impl_->open; }

std::uint64_t SessionClient::send(const Body& body) {
  Control c;
  c.body = body;
  {
    std::lock_guard lock(impl_->mutex);
    c.seq = impl_->next_seq++;
    impl_->sent[c.seq] = steady_seconds();
    // The state a recreated session starts from: the settings sent and the devices' last
    // points (once acknowledged), none of the actions.
    if (auto patch = as_spec(body))
      impl_->pending[c.seq] = [p = *patch](SessionSpec& s) { s = merged(std::move(s), p); };
    else if (const auto* points = std::get_if<DevicePoints>(&body))
      impl_->pending[c.seq] = moved(*points);
    // Messages no frame reflects (pedal off, a session that is not streaming) are forgotten.
    while (impl_->sent.size() > 4096) impl_->sent.erase(impl_->sent.begin());
  }
  impl_->enqueue(to_json(c));
  return c.seq;
}

std::uint64_t SessionClient::send_points(const DevicePoints& p) {
  std::uint64_t seq;
  {
    std::lock_guard lock(impl_->mutex);
    seq = impl_->next_seq++;
    impl_->sent[seq] = steady_seconds();
    impl_->pending[seq] = moved(p);
    while (impl_->sent.size() > 4096) impl_->sent.erase(impl_->sent.begin());
  }
  const std::vector<std::uint8_t> b = encode_device_points(seq, p);
  impl_->enqueue(std::string(b.begin(), b.end()), true);
  return seq;
}

void SessionClient::send_binary(std::string raw) { impl_->enqueue(std::move(raw), true); }

void SessionClient::send_text(std::string raw) { impl_->enqueue(std::move(raw)); }

void SessionClient::close() { impl_->shutdown(); }

void SessionClient::remove() {
  const std::string sid = impl_->current_id();
  const HttpReply r = http_request(impl_->base_url, "DELETE", "/v1/sessions/" + sid, "",
                                   "application/json", 30.0, impl_->options.token);
  if (r.status != 204 && r.status != 200) throw_refusal(r, "delete session " + sid);
}

double steady_seconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

}  // namespace fluoro::protocol
