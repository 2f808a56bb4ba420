// Private: the transport the C++ client's session builds on (client.cpp): HTTP and TLS
// (client_http.cpp) and the wire log of what it receives (client_wire_log.cpp). Beast and Asio
// stay inside protocol/src.
#pragma once

#include <cstddef>
#include <memory>
#include <string>

#include <boost/asio/ssl.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>

#include "fluoro/protocol/client.h"

namespace fluoro::protocol::detail {

namespace beast = boost::beast;
namespace http = beast::http;
namespace asio = boost::asio;

using TlsStream = beast::ssl_stream<beast::tcp_stream>;

struct HostPort {
  std::string host, port;
  bool tls = false;  // https:// or wss://
};

// client_http.cpp: "http://host:port" (or https, ws, wss) taken apart; a client TLS context and
// handshake that checks the server's name; an answer as an HttpReply; a refusal thrown as the
// ClientError its error body describes.
HostPort parse_base(const std::string& url);
std::shared_ptr<asio::ssl::context> tls_context();
void tls_handshake(TlsStream& s, const std::string& host);
HttpReply reply_of(http::response<http::string_body>&& res);
[[noreturn]] void throw_refusal(const HttpReply& r, const std::string& what);

// client_wire_log.cpp: $FLUORO_WIRE_LOG's lines for an HTTP answer, an event and a frame header.
void wire_http(const std::string& method, const std::string& target, const HttpReply& r);
void wire_event(const std::string& session, const std::string& text);
void wire_frame(const std::string& session, const FrameHeader& h, std::size_t bytes);

}  // namespace fluoro::protocol::detail
