// The PROXY protocol, version 2 (HAProxy's send-proxy-v2; www.haproxy.org/download/2.6/doc/
// proxy-protocol.txt): the binary header a proxy sends first on each connection it opens to a
// node, naming the client it stands for. fluorod reads it only from a --trusted-proxy address,
// so that per-address caps and logs see the real client. Plain bytes in, no sockets: the
// listener reads, this checks (hostile input: every length and field bounded).
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>

namespace fluoro::server {

struct ProxyHeader {
  static constexpr std::size_t kFixed = 16;        // signature, version and command, family, length
  static constexpr std::size_t kMaxLength = 1024;  // what may follow (addresses and TLVs)
  // LOCAL: the proxy speaks for itself (its health checks): the connection is the proxy's own.
  bool local = false;
  std::string address;  // the client's (PROXY over TCP); empty when local or unspecified
  std::uint16_t port = 0;
};

// How many of the first n bytes agree with the signature: a header is under way while all do.
bool proxy_signature_prefix(const std::uint8_t* p, std::size_t n);
// The length that follows the fixed 16 bytes, from them; std::invalid_argument naming what is
// wrong (not the signature, not version 2, a command or length it does not take).
std::size_t proxy_header_length(const std::uint8_t* fixed16);
// The whole header (16 + proxy_header_length bytes). Throws std::invalid_argument naming what is
// wrong: an address block shorter than its family needs, a family it does not take.
ProxyHeader parse_proxy_header(const std::uint8_t* p, std::size_t n);

}  // namespace fluoro::server
