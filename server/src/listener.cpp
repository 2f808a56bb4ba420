// The listening socket: accepts, backs off when out of file descriptors, reads a trusted
// proxy's PROXY v2 header (proxy_protocol.h) for the client it stands for, refuses a connection
// over a cap with one short 503, and hands the others to an HTTP connection, TLS or plain. And
// listen() (server.h): the bind address, the TLS context, the first accept.
#include <algorithm>
#include <array>
#include <vector>

#include <boost/asio/read.hpp>
#include <boost/asio/strand.hpp>
#include <boost/asio/write.hpp>

#include "log.h"
#include "net.h"
#include "proxy_protocol.h"
#include "routing.h"

namespace fluoro::server {
namespace net {
namespace {

constexpr auto kAcceptBackoff = std::chrono::milliseconds(100);
constexpr auto kProxyHeaderTimeout = std::chrono::seconds(5);

// Who a connection is from: its peer, or the client a trusted proxy's header names.
struct Peer {
  std::string address;       // for the per-address cap
  std::string remote;        // "address:port", for the logs
  bool proxy_check = false;  // the proxy's LOCAL connection (a health check)
};

// A trusted proxy's connection: its first bytes, peeked, say whether a PROXY v2 header comes
// (the signature: no HTTP request or TLS hello starts so). If so the header is read (within
// kProxyHeaderTimeout, its length bounded) and checked; the connection then goes on as the
// client's. Without one, it is the proxy host's own. A header that is wrong closes it, logged.
class ProxyRead : public std::enable_shared_from_this<ProxyRead> {
 public:
  using Done = std::function<void(tcp::socket, Peer)>;
  ProxyRead(tcp::socket s, Peer proxy, Done done)
      : socket_(std::move(s)),
        timer_(socket_.get_executor()),
        proxy_(std::move(proxy)),
        done_(std::move(done)) {}
  void start() {
    timer_.expires_after(kProxyHeaderTimeout);
    timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      if (ec) return;
      beast::error_code ignored;
      self->socket_.close(ignored);  // the read below fails, and says so
      self->timed_out_ = true;
    });
    socket_.async_wait(tcp::socket::wait_read,
                       [self = shared_from_this()](beast::error_code ec) { self->peek(ec); });
  }

 private:
  void peek(beast::error_code ec) {
    std::array<std::uint8_t, ProxyHeader::kFixed> head{};
    std::size_t n = 0;
    if (!ec) n = socket_.receive(asio::buffer(head), tcp::socket::message_peek, ec);
    if (ec || n == 0) return fail("closed before its first byte");
    if (!proxy_signature_prefix(head.data(), n)) return finish(proxy_);  // the proxy host's own
    bytes_.resize(ProxyHeader::kFixed);
    asio::async_read(socket_, asio::buffer(bytes_),
                     [self = shared_from_this()](beast::error_code e, std::size_t) {
                       if (e) return self->fail("its PROXY header cut short");
                       self->rest();
                     });
  }
  void rest() {
    std::size_t length = 0;
    try {
      length = proxy_header_length(bytes_.data());
    } catch (const std::exception& e) {
      return fail(e.what());
    }
    bytes_.resize(ProxyHeader::kFixed + length);
    asio::async_read(socket_, asio::buffer(bytes_.data() + ProxyHeader::kFixed, length),
                     [self = shared_from_this()](beast::error_code e, std::size_t) {
                       if (e) return self->fail("its PROXY header cut short");
                       self->parsed();
                     });
  }
  void parsed() {
    ProxyHeader h;
    try {
      h = parse_proxy_header(bytes_.data(), bytes_.size());
    } catch (const std::exception& e) {
      return fail(e.what());
    }
    Peer p = proxy_;
    p.proxy_check = h.local;
    if (!h.local && !h.address.empty()) {
      p.address = h.address;
      p.remote = h.address + ":" + std::to_string(h.port);
    }
    finish(std::move(p));
  }
  void finish(Peer p) {
    timer_.cancel();
    done_(std::move(socket_), std::move(p));
  }
  void fail(const std::string& why) {
    timer_.cancel();
    FLUORO_LOG(warn, "connection from the trusted proxy "
                         << proxy_.remote
                         << " closed: " << (timed_out_ ? "no PROXY header within 5 s" : why));
    beast::error_code ignored;
    socket_.close(ignored);
  }

  tcp::socket socket_;
  asio::steady_timer timer_;
  Peer proxy_;
  Done done_;
  std::vector<std::uint8_t> bytes_;
  bool timed_out_ = false;
};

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
    Peer peer{remote.address().to_string(),
              remote.address().to_string() + ":" + std::to_string(remote.port())};
    const auto& trusted = server_.config().trusted_proxies;
    if (std::find(trusted.begin(), trusted.end(), peer.address) != trusted.end()) {
      std::make_shared<ProxyRead>(std::move(s), std::move(peer),
                                  [self = shared_from_this()](tcp::socket c, Peer p) {
                                    self->serve(std::move(c), std::move(p));
                                  })
          ->start();
      return;
    }
    serve(std::move(s), std::move(peer));
  }

  void serve(tcp::socket s, Peer peer) {
    beast::error_code ec;
    Slot slot = server_.admit_connection(peer.address, peer.proxy_check);
    if (!slot) {
      // Over a connection cap: one short answer (before any request is read: the id is the
      // server's), then the socket closes.
      static const std::string body = error_body(
          ApiError(ErrorCode::busy, "",
                   "too many connections (--max-connections, --max-connections-per-ip)"));
      LogFields f;
      f.request_id = make_request_id();
      f.remote = peer.remote;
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
      serve_http(TlsStream(beast::tcp_stream(std::move(s)), *tls_), server_, std::move(slot),
                 std::move(peer.remote));
    else
      serve_http(beast::tcp_stream(std::move(s)), server_, std::move(slot), std::move(peer.remote));
  }

  asio::io_context& ioc_;
  tcp::acceptor acceptor_;
  Server& server_;
  asio::steady_timer backoff_;
  bool warned_ = false;
  std::shared_ptr<asio::ssl::context> tls_;  // null: plain HTTP
};

}  // namespace
}  // namespace net

Listening listen(Server& server, boost::asio::io_context& ioc, const std::string& bind,
                 unsigned short port) {
  using namespace net;  // its names: beast, asio, tcp, Listener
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
