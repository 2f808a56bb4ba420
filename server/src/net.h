// The network side of fluorod (Boost.Beast), as Beast's chat-multi example splits it, one file
// per role: the listener (listener.cpp) accepts and hands each connection to an HTTP connection
// (http_connection.cpp), which hands REST requests to Server::handle and a stream route's to a
// WebSocket (ws_connection.cpp) or an MJPEG stream (mjpeg_connection.cpp). Each connection runs
// on a strand of its own; nothing here waits on the render thread, and the render thread never
// waits on a socket (frames arrive through Subscriber::frame). This header is what those files
// share, and only they include it: Beast stays out of everything else.
#pragma once

#include <chrono>
#include <memory>
#include <string>
#include <type_traits>

#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>

#include "server.h"
#include "tcp_rate.h"

namespace fluoro::server::net {

namespace beast = boost::beast;
namespace http = beast::http;
namespace asio = boost::asio;
using tcp = asio::ip::tcp;
using TlsStream = beast::ssl_stream<beast::tcp_stream>;  // --tls-cert: HTTPS and WSS on the port
template <class Stream>
constexpr bool kTls = std::is_same_v<Stream, TlsStream>;

constexpr auto kWriteTimeout = std::chrono::seconds(20);  // a frame or event a client does not take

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

// kUnsentBytes (tcp_rate.h) is what a stream's socket may hold unsent.
inline void bound_unsent(tcp::socket& socket) {
  const int bytes = kUnsentBytes;
  // Best effort: a kernel without the option sends as before.
  (void)::setsockopt(socket.native_handle(), IPPROTO_TCP, TCP_NOTSENT_LOWAT, &bytes, sizeof bytes);
}

// How each role hands a connection on: Stream is beast::tcp_stream or TlsStream (each file
// instantiates both). `slot` is the TCP connection's place under the caps, moving with it.
//
// listener.cpp -> http_connection.cpp: reads requests until the connection closes or upgrades.
// `remote`: the client as the logs name it, "address:port" (empty: the socket's peer).
template <class Stream>
void serve_http(Stream stream, Server& server, Slot slot, std::string remote);
// http_connection.cpp -> ws_connection.cpp: accepts the upgrade `req`, then joins the session.
template <class Stream>
void serve_websocket(Stream stream, Server& server, std::shared_ptr<Session> session, Slot slot,
                     http::request<http::string_body> req, const std::string& request_id);
// http_connection.cpp -> mjpeg_connection.cpp: answers the head, then joins the session.
template <class Stream>
void serve_mjpeg(Stream stream, Server& server, std::shared_ptr<Session> session, Slot slot,
                 const std::string& request_id);

}  // namespace fluoro::server::net
