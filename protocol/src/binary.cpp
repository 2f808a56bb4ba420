// The binary messages (little-endian whatever the host): the frame header before each frame's
// payload, and the FLDP point update a client may send instead of a device_points message.
#include <algorithm>
#include <bit>
#include <cstring>

#include "fluoro/protocol/messages.h"
#include "wire.h"

namespace fluoro::protocol {
namespace {

// ---- Frame headers ----
struct Writer {
  std::vector<std::uint8_t>& out;
  template <class T>
  void put(T v) {  // little-endian whatever the host
    std::uint8_t b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    if constexpr (std::endian::native == std::endian::big) std::reverse(b, b + sizeof(T));
    out.insert(out.end(), b, b + sizeof(T));
  }
};

struct Reader {
  const std::uint8_t* p;
  template <class T>
  T get() {
    std::uint8_t b[sizeof(T)];
    std::memcpy(b, p, sizeof(T));
    if constexpr (std::endian::native == std::endian::big) std::reverse(b, b + sizeof(T));
    p += sizeof(T);
    T v;
    std::memcpy(&v, b, sizeof(T));
    return v;
  }
};

}  // namespace

std::vector<std::uint8_t> encode(const FrameHeader& h) {
  std::vector<std::uint8_t> out;
  out.reserve(FrameHeader::kSize);
  out.insert(out.end(), FrameHeader::kMagic.begin(), FrameHeader::kMagic.end());
  Writer w{out};
  w.put(h.version);
  w.put(std::uint16_t(h.format));
  w.put(h.frame);
  w.put(h.capture_us);
  w.put(h.last_seq);
  w.put(h.render_us);
  w.put(h.encode_us);
  w.put(h.width);
  w.put(h.height);
  w.put(h.payload_bytes);
  w.put(h.flags);
  for (double m : h.projection) w.put(m);
  return out;
}

FrameHeader decode_frame_header(const std::uint8_t* data, std::size_t size) {
  if (size < FrameHeader::kSize)
    throw ProtocolError("", "frame of " + std::to_string(size) + " bytes is shorter than its " +
                                std::to_string(FrameHeader::kSize) + "-byte header");
  if (std::memcmp(data, FrameHeader::kMagic.data(), 4) != 0)
    throw ProtocolError("magic", "not a Fluoro frame");
  Reader r{data + 4};
  FrameHeader h;
  h.version = r.get<std::uint16_t>();
  if (h.version != kVersion)
    throw ProtocolError("version", "protocol version " + std::to_string(h.version) + " is not " +
                                       std::to_string(kVersion));
  const auto f = r.get<std::uint16_t>();
  if (f < 1 || f > 5) throw ProtocolError("format", "unknown pixel format " + std::to_string(f));
  h.format = PixelFormat(f);
  h.frame = r.get<std::uint64_t>();
  h.capture_us = r.get<std::uint64_t>();
  h.last_seq = r.get<std::uint64_t>();
  h.render_us = r.get<std::uint32_t>();
  h.encode_us = r.get<std::uint32_t>();
  h.width = r.get<std::uint32_t>();
  h.height = r.get<std::uint32_t>();
  h.payload_bytes = r.get<std::uint32_t>();
  h.flags = r.get<std::uint32_t>();
  if ((h.flags & ~FrameHeader::kKeyFrame) != 0)
    throw ProtocolError("flags", "unknown flags " + std::to_string(h.flags));
  for (double& m : h.projection) m = r.get<double>();
  if (size - FrameHeader::kSize != h.payload_bytes)
    throw ProtocolError("payload_bytes", "header says " + std::to_string(h.payload_bytes) +
                                             " bytes, frame holds " +
                                             std::to_string(size - FrameHeader::kSize));
  return h;
}

// ---- Point updates ----
namespace {
constexpr std::array<char, 4> kPointsMagic = {'F', 'L', 'D', 'P'};
constexpr std::size_t kPointsHeader = 20;
std::size_t points_offset(std::size_t id_bytes) { return (kPointsHeader + id_bytes + 3) / 4 * 4; }
}  // namespace

Control parse_device_points(const std::uint8_t* data, std::size_t size) {
  if (size < kPointsHeader)
    throw ProtocolError("", "a binary message of " + std::to_string(size) +
                                " bytes is shorter than the 20-byte FLDP header");
  if (std::memcmp(data, kPointsMagic.data(), 4) != 0)
    throw ProtocolError("magic", "binary messages are FLDP point updates only");
  Reader r{data + 4};
  const auto version = r.get<std::uint16_t>();
  if (version != 1)
    throw ProtocolError("version", "FLDP version " + std::to_string(version) + " is not 1");
  const auto n = r.get<std::uint8_t>();
  const auto reserved = r.get<std::uint8_t>();
  Control c;
  c.seq = r.get<std::uint64_t>();
  const auto k = r.get<std::uint32_t>();
  if (n < 1 || n > kMaxDeviceIdBytes)
    throw ProtocolError("id", "an id of " + std::to_string(n) + " bytes: 1 to " +
                                  std::to_string(kMaxDeviceIdBytes) + " are allowed");
  if (reserved != 0) throw ProtocolError("reserved", "must be 0");
  if (k < 2 || k > kMaxDevicePoints)
    throw ProtocolError("count", std::to_string(k) + " points: 2 to " +
                                     std::to_string(kMaxDevicePoints) + " are allowed");
  if (size < kPointsHeader + n)
    throw ProtocolError("id", "its " + std::to_string(n) + " bytes run past the message's end");
  const std::size_t from = points_offset(n), want = from + std::size_t(12) * k;
  if (size != want)
    throw ProtocolError("count", std::to_string(k) + " points with a " + std::to_string(n) +
                                     "-byte id make " + std::to_string(want) +
                                     " bytes; the message has " + std::to_string(size));
  DevicePoints p;
  p.id.assign(reinterpret_cast<const char*>(data + kPointsHeader), n);
  wire::check_device_id(p.id, "id");
  for (std::size_t b = kPointsHeader + n; b < from; ++b)
    if (data[b] != 0) throw ProtocolError("id", "the padding after the id must be zeros");
  p.points.resize(k);
  Reader pr{data + from};
  for (auto& q : p.points)
    for (double& v : q) v = pr.get<float>();
  check_device_points(p.points, "points");  // the bend rule: against the device (sim/devices.h)
  c.body = std::move(p);
  return c;
}

std::optional<std::uint64_t> device_points_seq(const std::uint8_t* data, std::size_t size) {
  if (size < 16 || std::memcmp(data, kPointsMagic.data(), 4) != 0) return std::nullopt;
  return Reader{data + 8}.get<std::uint64_t>();
}

std::vector<std::uint8_t> encode_device_points(std::uint64_t seq, const DevicePoints& p) {
  std::vector<std::uint8_t> out(kPointsMagic.begin(), kPointsMagic.end());
  out.reserve(points_offset(p.id.size()) + 12 * p.points.size());
  Writer w{out};
  w.put(std::uint16_t(1));
  w.put(std::uint8_t(p.id.size()));
  w.put(std::uint8_t(0));
  w.put(seq);
  w.put(std::uint32_t(p.points.size()));
  out.insert(out.end(), p.id.begin(), p.id.end());
  out.resize(points_offset(p.id.size()), 0);
  for (const auto& q : p.points)
    for (double v : q) w.put(float(v));
  return out;
}

}  // namespace fluoro::protocol
