// The C++ client's HTTP/1.1 transport, plain or TLS: one-shot requests (http_request), the TLS
// set-up the session's WebSocket shares (client.cpp), and a refused request as a ClientError.
#include "fluoro/protocol/client.h"

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <memory>

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <nlohmann/json.hpp>

#include "client_transport.h"

namespace fluoro::protocol {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace asio = boost::asio;
using tcp = asio::ip::tcp;
using detail::HostPort;
using detail::parse_base;
using detail::reply_of;
using detail::tls_context;
using detail::tls_handshake;
using detail::TlsStream;
using detail::wire_http;
using nlohmann::json;

}  // namespace

namespace detail {

HostPort parse_base(const std::string& url) {
  std::string s = url;
  bool tls = false;
  for (const char* scheme : {"http://", "ws://", "https://", "wss://"})
    if (s.rfind(scheme, 0) == 0) {
      tls = scheme[std::strlen(scheme) - 4] == 's';
      s = s.substr(std::strlen(scheme));
    }
  if (auto slash = s.find('/'); slash != std::string::npos) s = s.substr(0, slash);
  const auto colon = s.rfind(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == s.size())
    throw std::invalid_argument("url '" + url + "' must be http://host:port or https://host:port");
  return {s.substr(0, colon), s.substr(colon + 1), tls};
}

// A client TLS context: the system's trust store, or $FLUORO_CA_FILE (a test's own CA).
std::shared_ptr<asio::ssl::context> tls_context() {
  auto ctx = std::make_shared<asio::ssl::context>(asio::ssl::context::tls_client);
  ctx->set_default_verify_paths();
  if (const char* ca = std::getenv("FLUORO_CA_FILE"); ca && *ca) ctx->load_verify_file(ca);
  ctx->set_verify_mode(asio::ssl::verify_peer);
  return ctx;
}

// Name the server (SNI) and check its certificate against that name, then shake hands.
void tls_handshake(TlsStream& s, const std::string& host) {
  if (!SSL_set_tlsext_host_name(s.native_handle(), host.c_str()))
    throw beast::system_error(
        beast::error_code(int(::ERR_get_error()), asio::error::get_ssl_category()));
  s.set_verify_callback(asio::ssl::host_name_verification(host));
  s.handshake(asio::ssl::stream_base::client);
}

HttpReply reply_of(http::response<http::string_body>&& res) {
  HttpReply r;
  r.status = int(res.result_int());
  r.content_type = std::string(res[http::field::content_type]);
  r.body = std::move(res.body());
  for (const auto& f : res)
    r.headers.emplace_back(std::string(f.name_string()), std::string(f.value()));
  return r;
}

// The error body every refusal carries: {"error": {"code", "field", "message"}}.
[[noreturn]] void throw_refusal(const HttpReply& r, const std::string& what) {
  std::string code, field, message = r.body;
  try {
    const json j = json::parse(r.body);
    const json& e = j.at("error");
    code = e.value("code", "");
    field = e.value("field", "");
    message = e.value("message", "");
  } catch (const json::exception&) {
  }
  throw ClientError(r.status, code, field,
                    what + ": HTTP " + std::to_string(r.status) + ": " + message);
}

}  // namespace detail

namespace {

// One request and its answer on a connected stream (plain or TLS).
template <class Stream>
HttpReply exchange(Stream& stream, http::request<http::string_body>& req,
                   std::chrono::milliseconds timeout) {
  beast::get_lowest_layer(stream).expires_after(timeout);
  beast::error_code write_error;
  http::write(stream, req, write_error);  // a server may answer (413) before taking it all
  beast::flat_buffer buffer;
  http::response_parser<http::string_body> parser;
  parser.body_limit(std::uint64_t(1) << 32);
  beast::error_code read_error;
  http::read(stream, buffer, parser, read_error);
  if (read_error) throw beast::system_error(write_error ? write_error : read_error);
  HttpReply r = reply_of(parser.release());
  beast::error_code ec;
  beast::get_lowest_layer(stream).socket().shutdown(tcp::socket::shutdown_both, ec);
  return r;
}

}  // namespace

ClientError::ClientError(int status, std::string code, std::string field,
                         const std::string& message)
    : std::runtime_error(message),
      status_(status),
      code_(std::move(code)),
      field_(std::move(field)) {}

std::string HttpReply::header(const std::string& name) const {
  for (const auto& [k, v] : headers)
    if (beast::iequals(k, name)) return v;
  return "";
}

std::string token_from_env() {
  const char* t = std::getenv("FLUORO_TOKEN");
  return t ? t : "";
}

HttpReply http_request(const std::string& base_url, const std::string& method,
                       const std::string& target, const std::string& body,
                       const std::string& content_type, double timeout_s,
                       const std::string& token) {
  const HostPort hp = parse_base(base_url);
  asio::io_context ioc;
  const auto timeout = std::chrono::milliseconds(long(timeout_s * 1000));
  try {
    http::request<http::string_body> req(http::string_to_verb(method), target, 11);
    if (req.method() == http::verb::unknown)
      throw std::invalid_argument("unknown HTTP method " + method);
    req.set(http::field::host, hp.host + ":" + hp.port);
    req.set(http::field::user_agent, "fluoro-client");
    if (!token.empty()) req.set(http::field::authorization, "Bearer " + token);
    if (!body.empty() || req.method() == http::verb::post || req.method() == http::verb::put ||
        req.method() == http::verb::patch) {
      req.set(http::field::content_type, content_type);
      req.body() = body;
      req.prepare_payload();
    }
    tcp::resolver resolver(ioc);
    if (hp.tls) {
      const auto ctx = tls_context();
      TlsStream stream(ioc, *ctx);
      beast::get_lowest_layer(stream).expires_after(timeout);
      beast::get_lowest_layer(stream).connect(resolver.resolve(hp.host, hp.port));
      tls_handshake(stream, hp.host);
      HttpReply r = exchange(stream, req, timeout);
      wire_http(method, target, r);
      return r;
    }
    beast::tcp_stream stream(ioc);
    stream.expires_after(timeout);
    stream.connect(resolver.resolve(hp.host, hp.port));
    HttpReply r = exchange(stream, req, timeout);
    wire_http(method, target, r);
    return r;
  } catch (const beast::system_error& e) {
    throw std::runtime_error(method + " " + base_url + target + ": " + e.code().message());
  }
}

}  // namespace fluoro::protocol
