#include "proxy_protocol.h"

#include <arpa/inet.h>

#include <algorithm>
#include <cstring>
#include <stdexcept>

namespace fluoro::server {
namespace {

constexpr std::uint8_t kSignature[12] = {0x0D, 0x0A, 0x0D, 0x0A, 0x00, 0x0D,
                                         0x0A, 0x51, 0x55, 0x49, 0x54, 0x0A};

std::uint16_t be16(const std::uint8_t* p) { return std::uint16_t((p[0] << 8) | p[1]); }

}  // namespace

bool proxy_signature_prefix(const std::uint8_t* p, std::size_t n) {
  return std::equal(p, p + std::min(n, sizeof kSignature), kSignature);
}

std::size_t proxy_header_length(const std::uint8_t* h) {
  if (!std::equal(h, h + sizeof kSignature, kSignature))
    throw std::invalid_argument("not a PROXY protocol v2 signature");
  if ((h[12] >> 4) != 2)
    throw std::invalid_argument("PROXY protocol version " + std::to_string(h[12] >> 4) +
                                " (only 2 is taken)");
  if ((h[12] & 0x0F) > 1)
    throw std::invalid_argument("PROXY command " + std::to_string(h[12] & 0x0F) +
                                " (LOCAL 0 or PROXY 1)");
  const std::size_t n = be16(h + 14);
  if (n > ProxyHeader::kMaxLength)
    throw std::invalid_argument("a PROXY header of " + std::to_string(n) + " bytes (at most " +
                                std::to_string(ProxyHeader::kMaxLength) + ")");
  return n;
}

ProxyHeader parse_proxy_header(const std::uint8_t* p, std::size_t n) {
  if (n < ProxyHeader::kFixed) throw std::invalid_argument("a PROXY header cut short");
  const std::size_t length = proxy_header_length(p);
  if (n != ProxyHeader::kFixed + length)
    throw std::invalid_argument("a PROXY header whose length says " + std::to_string(length) +
                                " bytes, not " + std::to_string(n - ProxyHeader::kFixed));
  ProxyHeader h;
  h.local = (p[12] & 0x0F) == 0;
  if (h.local) return h;  // its addresses, if any, are to be ignored
  const std::uint8_t family = p[13];
  const std::uint8_t* a = p + ProxyHeader::kFixed;
  char text[INET6_ADDRSTRLEN] = {};
  if (family == 0x11) {  // TCP over IPv4: source, destination, their ports
    if (length < 12) throw std::invalid_argument("a PROXY TCP/IPv4 address block cut short");
    inet_ntop(AF_INET, a, text, sizeof text);
    h.port = be16(a + 8);
  } else if (family == 0x21) {  // TCP over IPv6
    if (length < 36) throw std::invalid_argument("a PROXY TCP/IPv6 address block cut short");
    inet_ntop(AF_INET6, a, text, sizeof text);
    h.port = be16(a + 32);
  } else if (family == 0x00) {  // unspecified: the connection's own addresses stand
    return h;
  } else {
    throw std::invalid_argument(
        "PROXY address family and protocol 0x" + std::string(1, "0123456789abcdef"[family >> 4]) +
        std::string(1, "0123456789abcdef"[family & 15]) + " (TCP over IPv4 or IPv6 only)");
  }
  h.address = text;
  return h;
}

}  // namespace fluoro::server
