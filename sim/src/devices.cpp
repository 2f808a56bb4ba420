#include "fluoro/sim/devices.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "fluoro/renderer/renderer.h"

namespace fluoro::sim {
namespace {

constexpr double kPi = 3.14159265358979323846;

std::string at(const std::string& field, std::size_t k) {
  return field + "[" + std::to_string(k) + "]";
}

std::string mm(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g mm", v);
  return b;
}

// The arc length s moved, where it must be, to a place a tube of radius r may be cut: at least
// r tan(a/2) from the joints of the segment it falls in, so that both pieces keep the bend rule
// (a flat cap right beside a joint would fold the piece's inner side over). Where the segment is
// too short for that, the nearer joint itself (the pieces then meet with flat caps).
double cuttable(const std::vector<glm::dvec3>& p, double s, double r) {
  const double margin = 2 * kMinSegmentMm;
  double a = 0;  // arc length at p[k]
  for (std::size_t k = 0; k + 1 < p.size(); ++k) {
    const double len = glm::distance(p[k], p[k + 1]), b = a + len;
    if (s <= b || k + 2 == p.size()) {
      if (s <= a || s >= b) return s;
      const double h0 = k > 0 ? tan_half_turn(p[k] - p[k - 1], p[k + 1] - p[k]) : 0;
      const double h1 = k + 2 < p.size() ? tan_half_turn(p[k + 1] - p[k], p[k + 2] - p[k + 1]) : 0;
      // A straight joint may be cut anywhere (polyline_between drops a sliver under
      // kMinSegmentMm); a bent one needs its reach and a margin.
      const double lo = h0 > 1e-9 ? a + r * h0 + margin : a;
      const double hi = h1 > 1e-9 ? b - r * h1 - margin : b;
      if (lo <= hi) return std::clamp(s, lo, hi);
      return s - a < b - s ? a : b;
    }
    a = b;
  }
  return s;
}

// The part of a polyline between arc lengths s0 < s1, cut where a tube of radius r may be.
std::vector<glm::dvec3> piece(const std::vector<glm::dvec3>& p, double length, double s0, double s1,
                              double r) {
  s0 = s0 <= 0 ? 0 : cuttable(p, s0, r);
  s1 = s1 >= length ? length : cuttable(p, s1, r);
  if (s1 - s0 < 2 * kMinSegmentMm) return {};
  return polyline_between(p, s0, s1);
}

void add(std::vector<DeviceTube>& into, std::vector<glm::dvec3> points, double outer, double inner,
         const std::string& material, double density = 0) {
  if (points.size() < 2) return;  // a piece too short to draw (a band past the proximal end)
  into.push_back(DeviceTube{std::move(points), outer, inner, material, density});
}

std::string device_field(std::size_t k) { return "devices[" + std::to_string(k) + "]"; }

// A coil's or a stent's helix, refused naming the device when it is too short to have a step.
std::vector<glm::dvec3> helix(const protocol::Device& d, std::size_t k,
                              std::vector<glm::dvec3> points) {
  if (points.size() < 2)
    throw InvalidSetting(device_field(k) + ".points",
                         std::string("a ") + protocol::to_string(d.kind) +
                             " shorter than one step of its helix (pitch / " +
                             std::to_string(protocol::kHelixPointsPerTurn) + ")");
  return points;
}

}  // namespace

std::vector<glm::dvec3> lps_points(const std::vector<protocol::DevicePoint>& p) {
  std::vector<glm::dvec3> out(p.size());
  for (std::size_t k = 0; k < p.size(); ++k) out[k] = {p[k][0], p[k][1], p[k][2]};
  return out;
}

double lumen_area_mm2(const protocol::Device& c) { return kPi * 0.25 * c.inner_mm * c.inner_mm; }

void check_bends(const std::vector<protocol::DevicePoint>& points, double r_mm,
                 const std::string& field) {
  const auto f = bend_fault(lps_points(points), r_mm);
  if (!f) return;
  using Kind = BendFault::Kind;
  const std::string here = at(field, f->point);
  switch (f->kind) {
    case Kind::short_segment:
      throw InvalidSetting(here, "lies within " + mm(kMinSegmentMm) + " of " +
                                     at(field, f->point - 1) + ": a zero-length segment");
    case Kind::sharp_turn: {
      char m[96];
      std::snprintf(m, sizeof m, "turns by %.1f degrees: at most 90 at a joint", f->turn_deg);
      throw InvalidSetting(here, m);
    }
    case Kind::tight_bend:
      throw InvalidSetting(
          here, "the segment from " + at(field, f->point - 1) + " is " + mm(f->length_mm) +
                    ", shorter than its bends need for a tube of radius " + mm(r_mm) +
                    " (r (tan(a0/2) + tan(a1/2)) = " + mm(f->need_mm) + ")");
  }
}

std::shared_ptr<const DeviceScene> device_scene(const std::vector<protocol::Device>& devices,
                                                const std::vector<LumenFill>& lumens, double t_s) {
  if (devices.empty()) return nullptr;
  auto scene = std::make_shared<DeviceScene>();
  using protocol::DeviceKind;
  for (std::size_t k = 0; k < devices.size(); ++k) {
    const protocol::Device& d = devices[k];
    const double r = d.bend_radius_mm();
    check_bends(d.points, r, device_field(k) + ".points");
    const std::vector<glm::dvec3> p = lps_points(d.points);
    const double length = polyline_length(p);
    // Checked when parsed too; here again since device_points may lengthen a coil or a stent.
    if (const double n = d.helix_points(); n > double(protocol::kMaxHelixPoints))
      throw InvalidSetting(device_field(k) + ".points",
                           std::string("a ") + protocol::to_string(d.kind) + " of " +
                               std::to_string(long(n)) + " helix points, over " +
                               std::to_string(protocol::kMaxHelixPoints));
    std::vector<DeviceTube> tubes;
    switch (d.kind) {
      case DeviceKind::guidewire: {
        const double tip = d.tip ? std::min(d.tip->length_mm, length) : 0;
        if (tip < length)
          add(tubes, piece(p, length, 0, length - tip, r), d.diameter_mm, 0, d.material);
        if (tip > 0)
          add(tubes, piece(p, length, length - tip, length, r), d.diameter_mm, 0, d.tip->material);
        break;
      }
      case DeviceKind::catheter: {
        add(tubes, p, d.outer_mm, d.inner_mm, d.material);
        for (const protocol::DeviceMarker& m : d.markers) {
          const double s1 = std::min(length, length - m.at_mm);
          const double s0 = std::max(0.0, length - m.at_mm - m.length_mm);
          if (s1 > s0)
            add(tubes, piece(p, length, s0, s1, r), d.outer_mm + 2 * protocol::kMarkerThicknessMm,
                d.outer_mm, m.material);
        }
        for (const LumenFill& f : lumens)
          if (f.id == d.id) {
            const double filled = std::min(length, f.filled_mm(t_s));
            if (filled > 0)
              add(tubes, piece(p, length, 0, filled, r), d.inner_mm, 0, kLumenIodine,
                  f.mg_ml / 1000);
          }
        break;
      }
      case DeviceKind::coil:
        add(tubes,
            helix(d, k, helix_around(p, d.loop_mm, d.pitch_mm, protocol::kHelixPointsPerTurn)),
            d.wire_mm, 0, d.material);
        break;
      case DeviceKind::stent:
        // A braid: `wires` wires of each hand, evenly spaced around the centreline. A real braid
        // passes each wire over and under the others; here the right-handed ones lie a wire's
        // thickness outside the left-handed ones (diameter_mm between them), so no two wires
        // overlap and none is counted twice, and the projection differs from a woven one only
        // by where along a wire its 0.1 mm jog in depth falls.
        for (int w = 0; w < d.wires; ++w)
          for (bool left : {false, true})
            add(tubes,
                helix(d, k,
                      helix_around(p, d.diameter_mm + (left ? -d.wire_mm : d.wire_mm), d.pitch_mm,
                                   protocol::kHelixPointsPerTurn, 2 * kPi * w / d.wires, left)),
                d.wire_mm, 0, d.material);
        break;
    }
    // The device alone first, so that a refusal names it; the set's own limits below.
    try {
      validate(DeviceScene{tubes});
    } catch (const std::exception& e) {
      throw InvalidSetting(device_field(k), e.what());
    }
    for (DeviceTube& t : tubes) scene->tubes.push_back(std::move(t));
  }
  try {
    validate(*scene);
  } catch (const std::exception& e) {
    throw InvalidSetting("devices", e.what());
  }
  return scene;
}

std::vector<protocol::TipPixel> tip_pixels(const std::vector<protocol::Device>& devices,
                                           const Projection& p, const Motion& motion) {
  std::vector<protocol::TipPixel> out;
  out.reserve(devices.size());
  for (const protocol::Device& d : devices) {
    const auto& q = d.points.back();
    const glm::dvec2 px = p.project(motion.moved({q[0], q[1], q[2]}));
    out.push_back({d.id, {px.x, px.y}});
  }
  return out;
}

std::vector<std::uint8_t> device_cover(const DeviceScene& scene, const Projection& p,
                                       double margin_px) {
  const int cols = p.detector.cols, rows = p.detector.rows;
  std::vector<std::uint8_t> cover(std::size_t(cols) * rows, 0);
  // A tube's radius in pixels at depth z from the source (magnified by sid / z), on the finer
  // of the two pixel pitches.
  const double pitch = std::min(p.detector.width_mm / cols, p.detector.height_mm / rows);
  auto radius_px = [&](glm::dvec3 x, double r_mm) {
    const double z = glm::dot(x - p.source, p.d);
    return z > 1e-6 ? r_mm * p.sid_mm / z / pitch : 1e9;
  };
  for (const DeviceTube& t : scene.tubes) {
    const double r = 0.5 * t.outer_mm;
    for (std::size_t k = 0; k + 1 < t.points.size(); ++k) {
      const glm::dvec2 a = p.project(t.points[k]), b = p.project(t.points[k + 1]);
      const double reach =
          std::max(radius_px(t.points[k], r), radius_px(t.points[k + 1], r)) + margin_px;
      if (!std::isfinite(a.x + a.y + b.x + b.y) || reach > cols + rows) continue;
      const int i0 = std::max(0, int(std::floor(std::min(a.x, b.x) - reach)));
      const int i1 = std::min(cols - 1, int(std::ceil(std::max(a.x, b.x) + reach)));
      const int j0 = std::max(0, int(std::floor(std::min(a.y, b.y) - reach)));
      const int j1 = std::min(rows - 1, int(std::ceil(std::max(a.y, b.y) + reach)));
      const glm::dvec2 ab = b - a;
      const double ab2 = glm::dot(ab, ab);
      for (int j = j0; j <= j1; ++j)
        for (int i = i0; i <= i1; ++i) {
          const glm::dvec2 c(i, j);
          const double u = ab2 > 0 ? std::clamp(glm::dot(c - a, ab) / ab2, 0.0, 1.0) : 0.0;
          const glm::dvec2 e = c - (a + u * ab);
          if (glm::dot(e, e) <= reach * reach) cover[std::size_t(j) * cols + i] = 1;
        }
    }
  }
  return cover;
}

}  // namespace fluoro::sim
