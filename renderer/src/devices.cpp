// Devices, GL-free: the material catalogue (xraylib), validation, the segments a scene is cut
// into, polyline helpers and the exact chord reference (devices.h).
#include <algorithm>
#include <cmath>
#include <map>
#include <sstream>

#include "device_segments.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/spectrum.h"
#include "xrl_call.h"

namespace fluoro {

// ---- Materials -------------------------------------------------------------------------------

// Compositions by mass and densities from the alloys' and compounds' data sheets (ASTM F2063
// nitinol, ASTM F138 316L, ASTM F90 L605); the filled polymers' densities follow from their
// parts' (1/rho = sum w_i / rho_i; Pebax 7233 1.01 g/cm^3, BaSO4 4.50, W 19.3). Pebax is taken
// as nylon-12's repeat unit C12H23NO, its hard block.
const std::vector<DeviceMaterial>& device_materials() {
  auto filled = [](double w, double rho_filler) {
    return 1.0 / ((1.0 - w) / 1.01 + w / rho_filler);
  };
  static const std::vector<DeviceMaterial> m = {
      {"nitinol",
       "NiTi, 55.8 % Ni by mass (guidewire cores, stents)",
       6.45,
       {{"Ni", 0.558}, {"Ti", 0.442}}},
      {"stainless_steel",
       "316L stainless steel (guidewire cores)",
       8.0,
       {{"Fe", 0.655}, {"Cr", 0.17}, {"Ni", 0.12}, {"Mo", 0.025}, {"Mn", 0.02}, {"Si", 0.01}}},
      {"pt_w",
       "platinum-tungsten 92/8 (radiopaque guidewire tip coils)",
       21.4,
       {{"Pt", 0.92}, {"W", 0.08}}},
      {"pt_ir", "platinum-iridium 90/10 (marker bands)", 21.55, {{"Pt", 0.9}, {"Ir", 0.1}}},
      {"platinum", "pure platinum (embolisation coils)", 21.45, {{"Pt", 1.0}}},
      {"tantalum", "pure tantalum (markers, coils)", 16.65, {{"Ta", 1.0}}},
      {"cocr",
       "cobalt-chromium L605 (stents)",
       9.13,
       {{"Co", 0.51}, {"Cr", 0.2}, {"W", 0.15}, {"Ni", 0.1}, {"Fe", 0.03}, {"Mn", 0.01}}},
      {"pebax", "Pebax without filler (catheter walls)", 1.01, {{"C12H23NO", 1.0}}},
      {"pebax_baso4_20",
       "Pebax with 20 % BaSO4 by mass",
       filled(0.2, 4.5),
       {{"C12H23NO", 0.8}, {"BaSO4", 0.2}}},
      {"pebax_baso4_30",
       "Pebax with 30 % BaSO4 by mass",
       filled(0.3, 4.5),
       {{"C12H23NO", 0.7}, {"BaSO4", 0.3}}},
      {"pebax_baso4_40",
       "Pebax with 40 % BaSO4 by mass",
       filled(0.4, 4.5),
       {{"C12H23NO", 0.6}, {"BaSO4", 0.4}}},
      {"pebax_w_20",
       "Pebax with 20 % tungsten powder by mass",
       filled(0.2, 19.3),
       {{"C12H23NO", 0.8}, {"W", 0.2}}},
      {kLumenIodine,
       "iodine (contrast in a lumen; the density is its concentration)",
       0.0,
       {{"I", 1.0}}},
  };
  return m;
}

const DeviceMaterial& device_material(std::string_view name) {
  for (const DeviceMaterial& m : device_materials())
    if (m.name == name) return m;
  std::string known;
  for (const DeviceMaterial& m : device_materials()) known += (known.empty() ? "" : ", ") + m.name;
  throw InvalidSetting(
      "devices", "devices: unknown material '" + std::string(name) + "' (known: " + known + ")");
}

double mass_attenuation(const DeviceMaterial& m, double kev) {
  // Iodine is the spectrum's own iodine (element 53), so a lumen and a vessel agree exactly.
  if (m.name == kLumenIodine) return mass_attenuation(Material::iodine, kev);
  double sum = 0;
  for (const auto& [part, w] : m.parts) sum += w * detail::xrl_compound(CS_Total_CP, part, kev);
  return sum;
}

// ---- Polylines -------------------------------------------------------------------------------

DeviceScene moved_by(const DeviceScene& scene, const Motion& m) {
  DeviceScene out = scene;
  for (DeviceTube& t : out.tubes)
    for (glm::dvec3& q : t.points) q = m.moved(q);
  return out;
}

double polyline_length(const std::vector<glm::dvec3>& points) {
  double s = 0;
  for (std::size_t k = 1; k < points.size(); ++k) s += glm::distance(points[k - 1], points[k]);
  return s;
}

std::vector<glm::dvec3> polyline_between(const std::vector<glm::dvec3>& points, double s0,
                                         double s1) {
  std::vector<glm::dvec3> out;
  if (points.size() < 2 || !(s1 > s0)) return out;
  double s = 0;  // arc length at points[k - 1]
  for (std::size_t k = 1; k < points.size(); ++k) {
    const double len = glm::distance(points[k - 1], points[k]);
    const double a = s, b = s + len;
    s = b;
    if (b <= s0 || len <= 0) continue;
    auto at = [&](double x) {
      return points[k - 1] + (points[k] - points[k - 1]) * ((x - a) / len);
    };
    if (out.empty()) out.push_back(at(std::max(s0, a)));
    if (b >= s1) {
      const glm::dvec3 end = at(std::min(s1, b));
      if (glm::distance(end, out.back()) >= kMinSegmentMm) out.push_back(end);
      break;
    }
    if (glm::distance(points[k], out.back()) >= kMinSegmentMm) out.push_back(points[k]);
  }
  if (out.size() < 2) out.clear();
  return out;
}

std::vector<glm::dvec3> smooth_polyline(const std::vector<glm::dvec3>& corners, double step_mm) {
  std::vector<glm::dvec3> p = corners;
  for (int round = 0; round < 6 && p.size() > 2; ++round) {
    std::vector<glm::dvec3> q{p.front()};
    for (std::size_t k = 0; k + 1 < p.size(); ++k) {
      q.push_back(0.75 * p[k] + 0.25 * p[k + 1]);
      q.push_back(0.25 * p[k] + 0.75 * p[k + 1]);
    }
    q.push_back(p.back());
    p = std::move(q);
  }
  const double total = polyline_length(p);
  if (!(step_mm > 0) || total <= 0) return p;
  std::vector<glm::dvec3> out;
  const int n = std::max(1, int(std::round(total / step_mm)));
  double s = 0;
  std::size_t k = 1;
  for (int i = 0; i <= n; ++i) {
    const double want = total * i / n;
    while (k + 1 < p.size() && s + glm::distance(p[k - 1], p[k]) < want) {
      s += glm::distance(p[k - 1], p[k]);
      ++k;
    }
    const double len = glm::distance(p[k - 1], p[k]);
    out.push_back(p[k - 1] + (p[k] - p[k - 1]) * std::clamp((want - s) / len, 0.0, 1.0));
  }
  return out;
}

std::vector<glm::dvec3> helix_around(const std::vector<glm::dvec3>& centreline, double loop_mm,
                                     double pitch_mm, int per_turn, double phase_rad,
                                     bool left_handed) {
  std::vector<glm::dvec3> out;
  const double total = polyline_length(centreline);
  if (centreline.size() < 2 || total <= 0 || pitch_mm <= 0 || per_turn < 3) return out;
  const double radius = 0.5 * loop_mm;
  const double ds = pitch_mm / per_turn;  // centreline advance per helix point
  // Parallel transport of a normal along the centreline (no twist added by the frame).
  glm::dvec3 t = glm::normalize(centreline[1] - centreline[0]);
  glm::dvec3 n = glm::cross(t, std::abs(t.z) < 0.9 ? glm::dvec3(0, 0, 1) : glm::dvec3(1, 0, 0));
  n = glm::normalize(n);
  std::size_t k = 1;
  double seg_start = 0, seg_len = glm::distance(centreline[0], centreline[1]);
  const int steps = int(std::floor(total / ds));
  for (int i = 0; i <= steps; ++i) {
    const double s = i * ds;
    while (s > seg_start + seg_len && k + 1 < centreline.size()) {
      seg_start += seg_len;
      ++k;
      seg_len = glm::distance(centreline[k - 1], centreline[k]);
      const glm::dvec3 t1 = glm::normalize(centreline[k] - centreline[k - 1]);
      n = glm::normalize(n - glm::dot(n, t1) * t1);  // transported to the new tangent
      t = t1;
    }
    const glm::dvec3 c = centreline[k - 1] + t * std::min(s - seg_start, seg_len);
    const glm::dvec3 b = glm::cross(t, n);
    const double phi = phase_rad + (left_handed ? -2.0 : 2.0) * M_PI * s / pitch_mm;
    out.push_back(c + radius * (std::cos(phi) * n + std::sin(phi) * b));
  }
  return out;
}

// ---- Validation and cutting ------------------------------------------------------------------

namespace {

std::string at_point(std::size_t tube, std::size_t point) {
  return "devices: tube " + std::to_string(tube) + ", point " + std::to_string(point);
}

}  // namespace

namespace detail {

DeviceSegments cut(const DeviceScene& scene) {
  DeviceSegments out;
  std::size_t count = 0;
  for (const DeviceTube& t : scene.tubes) count += t.points.size();
  if (count > kMaxDeviceSegments + scene.tubes.size())
    throw InvalidSetting("devices", "devices: " + std::to_string(count) + " points; at most " +
                                        std::to_string(kMaxDeviceSegments) + " segments a frame");
  out.segments.reserve(count);
  for (std::size_t ti = 0; ti < scene.tubes.size(); ++ti) {
    const DeviceTube& t = scene.tubes[ti];
    const std::string tube = "devices: tube " + std::to_string(ti);
    if (t.points.size() < 2)
      throw InvalidSetting("devices",
                           tube + ": at least 2 points, got " + std::to_string(t.points.size()));
    if (!(std::isfinite(t.outer_mm) && t.outer_mm > 0 && t.outer_mm <= 50))
      throw InvalidSetting("devices", tube + ": outer diameter must be in (0, 50] mm");
    if (!(std::isfinite(t.inner_mm) && t.inner_mm >= 0 && t.inner_mm < t.outer_mm))
      throw InvalidSetting("devices",
                           tube + ": inner diameter must be at least 0 and below the outer");
    const DeviceMaterial& m = device_material(t.material);
    const double rho = t.density_g_cm3 > 0 ? t.density_g_cm3 : m.density_g_cm3;
    if (!(std::isfinite(t.density_g_cm3) && t.density_g_cm3 >= 0 && t.density_g_cm3 <= 30) ||
        rho <= 0)
      throw InvalidSetting("devices", tube + ": density must be in (0, 30] g/cm^3 (" + t.material +
                                          " has none of its own)");
    int slot = -1;
    for (std::size_t k = 0; k < out.slots.size(); ++k)
      if (out.slots[k].material == t.material && out.slots[k].density_g_cm3 == rho) slot = int(k);
    if (slot < 0) {
      if (out.slots.size() >= std::size_t(kMaxDeviceMaterials))
        throw InvalidSetting("devices", "devices: at most " + std::to_string(kMaxDeviceMaterials) +
                                            " materials (material and density) a frame");
      slot = int(out.slots.size());
      out.slots.push_back({t.material, rho});
    }
    const std::vector<glm::dvec3>& p = t.points;
    for (std::size_t k = 0; k < p.size(); ++k)
      if (!std::isfinite(p[k].x) || !std::isfinite(p[k].y) || !std::isfinite(p[k].z) ||
          glm::length(p[k]) > 1e5)
        throw InvalidSetting("devices", at_point(ti, k) + " is not finite or beyond 100 m");
    const double r = 0.5 * t.outer_mm;
    if (const auto f = bend_fault(p, r)) {
      using Kind = BendFault::Kind;
      const std::string where = at_point(ti, f->point);
      if (f->kind == Kind::short_segment)
        throw InvalidSetting(
            "devices", where + ": a segment shorter than " + std::to_string(kMinSegmentMm) + " mm");
      if (f->kind == Kind::sharp_turn)
        throw InvalidSetting("devices", where + ": a turn of more than 90 degrees");
      throw InvalidSetting("devices", where + ": a bend sharper than the tube (radius " +
                                          std::to_string(r) + " mm) allows on a " +
                                          std::to_string(f->length_mm) + " mm segment");
    }
    const std::size_t n = p.size() - 1;
    std::vector<glm::dvec3> dir(n);
    std::vector<double> len(n);
    for (std::size_t k = 0; k < n; ++k) {
      len[k] = glm::distance(p[k], p[k + 1]);
      dir[k] = (p[k + 1] - p[k]) / len[k];
    }
    for (std::size_t k = 0; k < n; ++k) {
      DeviceSegment s;
      s.p0 = p[k];
      s.axis = dir[k];
      s.length = len[k];
      s.r_out = r;
      s.r_in = 0.5 * t.inner_mm;
      s.slot = slot;
      if (k > 0) {
        s.n0 = glm::normalize(dir[k - 1] + dir[k]);
        s.tan0 = tan_half_turn(dir[k - 1], dir[k]);
      } else {
        s.n0 = dir[k];
        s.cap0 = true;
      }
      if (k + 1 < n) {
        s.n1 = glm::normalize(dir[k] + dir[k + 1]);
        s.tan1 = tan_half_turn(dir[k], dir[k + 1]);
      } else {
        s.n1 = dir[k];
        s.cap1 = true;
      }
      out.segments.push_back(s);
    }
  }
  return out;
}

bool ray_interval(const DeviceSegment& s, double r, glm::dvec3 o, glm::dvec3 D, double& t0,
                  double& t1) {
  t0 = 0;
  t1 = 1;
  const glm::dvec3 w = o - s.p0;
  // The cylinder: |w_perp + t D_perp|^2 <= r^2; the discriminant in Lagrange's form,
  // A r^2 - |D_perp x w_perp|^2, has no cancellation of the large terms.
  const glm::dvec3 dp = D - glm::dot(D, s.axis) * s.axis;
  const glm::dvec3 wp = w - glm::dot(w, s.axis) * s.axis;
  const double A = glm::dot(dp, dp);
  if (A < 1e-300) {
    if (glm::dot(wp, wp) > r * r) return false;
  } else {
    const glm::dvec3 c = glm::cross(dp, wp);
    const double disc = A * r * r - glm::dot(c, c);
    if (disc <= 0) return false;
    const double B = glm::dot(wp, dp), q = std::sqrt(disc);
    t0 = std::max(t0, (-B - q) / A);
    t1 = std::min(t1, (-B + q) / A);
  }
  // The planes: (o + t D - p0).n0 >= 0 and (o + t D - p1).n1 <= 0.
  auto half = [&](glm::dvec3 n, double offset, bool at_least) {
    const double dn = glm::dot(D, n);
    const double sign = at_least ? 1.0 : -1.0;  // make both "sign * (offset + t dn) >= 0"
    const double a = sign * offset, b = sign * dn;
    if (b == 0) return a >= 0;
    const double t = -a / b;
    if (b > 0)
      t0 = std::max(t0, t);
    else
      t1 = std::min(t1, t);
    return true;
  };
  if (!half(s.n0, glm::dot(w, s.n0), true)) return false;
  if (!half(s.n1, glm::dot(o - s.p1(), s.n1), false)) return false;
  return t1 > t0;
}

namespace {

// A plane's rim: c + cos(th) e1 + sin(th) e2, the point of the cylinder's surface in the
// direction cos(th) b1 + sin(th) b2 across the axis, taken along the axis onto the plane
// (a.n >= cos 45 degrees: no joint turns by more than 90).
struct Rim {
  glm::dvec3 c, b1, b2, e1, e2;
};
Rim rim_of(const DeviceSegment& s, int plane, double r) {
  Rim k;
  const glm::dvec3 n = plane == 0 ? s.n0 : s.n1, a = s.axis;
  k.c = plane == 0 ? s.p0 : s.p1();
  k.b1 = glm::normalize(
      glm::cross(a, std::abs(a.x) < 0.9 ? glm::dvec3(1, 0, 0) : glm::dvec3(0, 1, 0)));
  k.b2 = glm::cross(a, k.b1);
  const double an = glm::dot(a, n);
  k.e1 = r * (k.b1 - glm::dot(k.b1, n) / an * a);
  k.e2 = r * (k.b2 - glm::dot(k.b2, n) / an * a);
  return k;
}

}  // namespace

std::optional<std::pair<double, double>> rim_extent(const DeviceSegment& s, int plane, double r,
                                                    const std::array<double, 12>& m,
                                                    glm::dvec2 dir) {
  const auto [c, b1, b2, e1, e2] = rim_of(s, plane, r);
  const glm::dvec3 num(dir.x * m[0] + dir.y * m[4], dir.x * m[1] + dir.y * m[5],
                       dir.x * m[2] + dir.y * m[6]);
  const glm::dvec3 den(m[8], m[9], m[10]);
  const double a0 = glm::dot(num, c) + dir.x * m[3] + dir.y * m[7];
  const double a1 = glm::dot(num, e1), a2 = glm::dot(num, e2);
  const double d0 = glm::dot(den, c) + m[11], d1 = glm::dot(den, e1), d2 = glm::dot(den, e2);
  if (!(d0 > std::hypot(d1, d2) * (1 + 1e-9))) return std::nullopt;
  // f = N / D along the rim; f' = 0 where P sin(th) + Q cos(th) + R = 0.
  const double P = a0 * d1 - a1 * d0, Q = a2 * d0 - a0 * d2, R = a2 * d1 - a1 * d2;
  const double rho = std::hypot(P, Q);
  if (!(rho > 0)) return std::make_pair(a0 / d0, a0 / d0);
  auto f = [&](double th) {
    return (a0 + a1 * std::cos(th) + a2 * std::sin(th)) /
           (d0 + d1 * std::cos(th) + d2 * std::sin(th));
  };
  const double psi = std::atan2(P, Q), delta = std::acos(std::clamp(-R / rho, -1.0, 1.0));
  const double f1 = f(psi + delta), f2 = f(psi - delta);
  return std::make_pair(std::min(f1, f2), std::max(f1, f2));
}

std::pair<double, double> rim_contacts(const DeviceSegment& s, int plane, double r,
                                       const std::array<double, 12>& m, glm::dvec2 dir,
                                       glm::dvec3 source) {
  // (No structured binding: clang 15 does not let a lambda capture one.)
  const Rim k = rim_of(s, plane, r);
  const glm::dvec3 &c = k.c, &e1 = k.e1, &e2 = k.e2;
  // A ray from the source grazes the surface point at th where (c - source).n(th) = -r, n(th)
  // = cos(th) b1 + sin(th) b2 the surface's normal there.
  const double A = glm::dot(c - source, k.b1), B = glm::dot(c - source, k.b2);
  const double rho = std::hypot(A, B);
  const double psi = std::atan2(B, A), delta = std::acos(std::clamp(-r / rho, -1.0, 1.0));
  auto at = [&](double th) {
    const glm::dvec3 x = c + std::cos(th) * e1 + std::sin(th) * e2;
    const double w = m[8] * x.x + m[9] * x.y + m[10] * x.z + m[11];
    return (dir.x * (m[0] * x.x + m[1] * x.y + m[2] * x.z + m[3]) +
            dir.y * (m[4] * x.x + m[5] * x.y + m[6] * x.z + m[7])) /
           w;
  };
  return {at(psi + delta), at(psi - delta)};
}

}  // namespace detail

void validate(const DeviceScene& scene) { (void)detail::cut(scene); }

double chord_mm(const DeviceTube& tube, glm::dvec3 a, glm::dvec3 b) {
  DeviceScene one;
  one.tubes.push_back(tube);
  const detail::DeviceSegments cut = detail::cut(one);
  const glm::dvec3 D = b - a;
  const double len = glm::length(D);
  double sum = 0, t0, t1;
  for (const detail::DeviceSegment& s : cut.segments) {
    if (detail::ray_interval(s, s.r_out, a, D, t0, t1)) sum += t1 - t0;
    if (s.r_in > 0 && detail::ray_interval(s, s.r_in, a, D, t0, t1)) sum -= t1 - t0;
  }
  return sum * len;
}

}  // namespace fluoro
