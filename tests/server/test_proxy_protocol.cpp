// The PROXY v2 header a --trusted-proxy sends (server/src/proxy_protocol.h), byte by byte as
// HAProxy writes it, and every way a hostile one can be wrong: each refused by name.
#include <gtest/gtest.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "proxy_protocol.h"

using namespace fluoro::server;

namespace {

using Bytes = std::vector<std::uint8_t>;

// The 16 fixed bytes and what follows: version/command, family, then the address block.
Bytes header(std::uint8_t ver_cmd, std::uint8_t family, const Bytes& block) {
  Bytes b = {0x0D,
             0x0A,
             0x0D,
             0x0A,
             0x00,
             0x0D,
             0x0A,
             0x51,
             0x55,
             0x49,
             0x54,
             0x0A,
             ver_cmd,
             family,
             std::uint8_t(block.size() >> 8),
             std::uint8_t(block.size() & 0xFF)};
  b.insert(b.end(), block.begin(), block.end());
  return b;
}

std::string refusal(const Bytes& b) {
  try {
    parse_proxy_header(b.data(), b.size());
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

// 203.0.113.7:51234 to 192.0.2.1:8080, and a TLV (PP2_TYPE_UNIQUE_ID) that is skipped.
const Bytes kIpv4 = {203,  0,    113,  7,    192,  0,    2,   1,  0xC8,
                     0x22, 0x1F, 0x90, 0x05, 0x00, 0x02, 'i', 'd'};

}  // namespace

TEST(ProxyProtocol, AProxyHeaderNamesTheClient) {
  const Bytes b = header(0x21, 0x11, kIpv4);
  EXPECT_TRUE(proxy_signature_prefix(b.data(), 3));
  EXPECT_EQ(proxy_header_length(b.data()), kIpv4.size());
  const ProxyHeader h = parse_proxy_header(b.data(), b.size());
  EXPECT_FALSE(h.local);
  EXPECT_EQ(h.address, "203.0.113.7");
  EXPECT_EQ(h.port, 51234);
  Bytes v6(36, 0);
  v6[0] = 0x20, v6[1] = 0x01, v6[2] = 0x0d, v6[3] = 0xb8, v6[15] = 0x05;  // 2001:db8::5
  v6[32] = 0x01, v6[33] = 0xBB;
  const ProxyHeader h6 = parse_proxy_header(header(0x21, 0x21, v6).data(), 16 + 36);
  EXPECT_EQ(h6.address, "2001:db8::5");
  EXPECT_EQ(h6.port, 443);
}

// HAProxy's health checks (check-send-proxy) are LOCAL: the proxy's own, whatever the block.
TEST(ProxyProtocol, ALocalHeaderIsTheProxysOwn) {
  const ProxyHeader h = parse_proxy_header(header(0x20, 0x00, {}).data(), 16);
  EXPECT_TRUE(h.local);
  EXPECT_EQ(h.address, "");
  EXPECT_TRUE(parse_proxy_header(header(0x20, 0x11, kIpv4).data(), 16 + kIpv4.size()).local);
  EXPECT_FALSE(parse_proxy_header(header(0x21, 0x00, {}).data(), 16).local);
}

TEST(ProxyProtocol, PlainHttpAndTlsAreNoHeader) {
  const std::string get = "GET /healthz HTTP/1.1\r\n";
  EXPECT_FALSE(proxy_signature_prefix(reinterpret_cast<const std::uint8_t*>(get.data()), 16));
  const std::uint8_t hello[] = {0x16, 0x03, 0x01};
  EXPECT_FALSE(proxy_signature_prefix(hello, 3));
  // Version 1 (text) is not taken: a v1 line is not the v2 signature.
  const std::string v1 = "PROXY TCP4 203.0.113.7 192.0.2.1 51234 8080\r\n";
  EXPECT_FALSE(proxy_signature_prefix(reinterpret_cast<const std::uint8_t*>(v1.data()), 16));
}

TEST(ProxyProtocol, AHostileHeaderIsRefusedByName) {
  Bytes bad = header(0x21, 0x11, kIpv4);
  bad[3] = 0x0B;
  EXPECT_EQ(refusal(bad), "not a PROXY protocol v2 signature");
  EXPECT_EQ(refusal(header(0x11, 0x11, kIpv4)), "PROXY protocol version 1 (only 2 is taken)");
  EXPECT_EQ(refusal(header(0x22, 0x11, kIpv4)), "PROXY command 2 (LOCAL 0 or PROXY 1)");
  EXPECT_EQ(refusal(header(0x21, 0x11, Bytes(4000, 0))),
            "a PROXY header of 4000 bytes (at most 1024)");
  EXPECT_EQ(refusal(header(0x21, 0x11, Bytes(11, 0))), "a PROXY TCP/IPv4 address block cut short");
  EXPECT_EQ(refusal(header(0x21, 0x21, Bytes(35, 0))), "a PROXY TCP/IPv6 address block cut short");
  EXPECT_EQ(refusal(header(0x21, 0x31, Bytes(216, 0))),
            "PROXY address family and protocol 0x31 (TCP over IPv4 or IPv6 only)");
  EXPECT_EQ(refusal(header(0x21, 0x12, kIpv4)),
            "PROXY address family and protocol 0x12 (TCP over IPv4 or IPv6 only)");
  // The length field and the bytes given disagree (a header that lies about its size).
  Bytes lying = header(0x21, 0x11, kIpv4);
  lying[15] = 0xFF;
  EXPECT_EQ(refusal(lying), "a PROXY header whose length says 255 bytes, not 17");
  EXPECT_EQ(refusal(Bytes(lying.begin(), lying.begin() + 10)), "a PROXY header cut short");
}
