// A device path through a chain of straight vessel axes (GET /v1/volumes/{id}/vessels): the
// axes ordered end to end, their corners rounded with circular fillets, resampled at a fixed arc
// length. A guidewire or catheter laid along it obeys the protocol's bend rules (at most 90
// degrees a joint, r (tan(a0/2) + tan(a1/2)) <= segment length) for any tube up to
// kMaxTubeRadiusMm. Header-only: fluoro-trainer uses it, and the daemon tests check it against
// the phantom; client-demo/web/vessels.js is the same construction for the page.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

namespace fluoro::trainer {

// LPS mm (a type of its own, so that its operators are found beside it).
struct Vec3 {
  double x = 0, y = 0, z = 0;
  double operator[](int i) const { return i == 0 ? x : i == 1 ? y : z; }
  double& operator[](int i) { return i == 0 ? x : i == 1 ? y : z; }
};

inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator*(double s, Vec3 a) { return {s * a.x, s * a.y, s * a.z}; }
inline double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline double norm(Vec3 a) { return std::sqrt(dot(a, a)); }
inline Vec3 unit(Vec3 a) { return (1.0 / norm(a)) * a; }

// One vessel as the server summarises it: its label, axis ends (LPS mm) and radius.
struct VesselAxis {
  int label = 0;
  Vec3 a{}, b{};
  double radius_mm = 0;
};

struct PathOptions {
  double step_mm = 1.0;  // arc length between samples
  // A fillet keeps within this share of the narrower vessel's radius of the straight axes (the
  // corner's deviation R (1 - cos(theta/2))), so the path stays inside both lumens.
  double deviation_share = 0.5;
  double max_fillet_mm = 60;  // no rounder than this
};
// The thickest tube (outer radius, mm) a path must carry: a 8 F catheter is 1.33 mm.
inline constexpr double kMaxTubeRadiusMm = 1.4;

struct VesselPath {
  std::vector<Vec3> points;       // proximal (the chain's first vessel) to distal
  double step_mm = 0;             // arc length between them: length / a whole number of steps
  double length_mm = 0;           // of the curve (the polyline's is shorter by under 1e-4)
  std::vector<double> fillet_mm;  // the radius of each corner's fillet, in chain order
};

namespace detail {

// Where two axes meet: the midpoint of the lines' closest approach, or the midpoint of the two
// facing ends when the lines are near parallel or meet far from where the ends are.
inline Vec3 corner(Vec3 a0, Vec3 a1, Vec3 b0, Vec3 b1, double reach) {
  const Vec3 mid = 0.5 * (a1 + b0);
  const Vec3 u = unit(a1 - a0), v = unit(b1 - b0), w = a0 - b0;
  const double uv = dot(u, v), den = 1.0 - uv * uv;
  if (den < 1e-3) return mid;  // within 2 degrees of parallel
  const double s = (uv * dot(v, w) - dot(u, w)) / den, t = (dot(v, w) - uv * dot(u, w)) / den;
  const Vec3 c = 0.5 * ((a0 + s * u) + (b0 + t * v));
  return norm(c - mid) <= reach ? c : mid;
}

inline Vec3 lerp(Vec3 a, Vec3 b, double t) { return a + t * (b - a); }

}  // namespace detail

// Throws std::invalid_argument naming the vessel (by label) when the chain cannot be a path: a
// vessel of zero length, a joint that turns back on itself, or a corner too tight for a fillet
// of at least 2 tube radii.
inline VesselPath vessel_path(const std::vector<VesselAxis>& chain, const PathOptions& o = {}) {
  if (chain.empty()) throw std::invalid_argument("vessels: no vessel to follow");
  for (const VesselAxis& v : chain)
    if (norm(v.b - v.a) < 1e-6)
      throw std::invalid_argument("vessels: label " + std::to_string(v.label) +
                                  " has no length (one voxel?)");
  // Each axis oriented to start at the end nearest the previous one's end (the first: to end
  // nearest the second vessel).
  std::vector<std::array<Vec3, 2>> seg;
  for (std::size_t k = 0; k < chain.size(); ++k) {
    Vec3 a = chain[k].a, b = chain[k].b;
    if (k == 0 && chain.size() > 1) {
      const auto& n = chain[1];
      if (std::min(norm(a - n.a), norm(a - n.b)) < std::min(norm(b - n.a), norm(b - n.b)))
        std::swap(a, b);
    } else if (k > 0 && norm(b - seg.back()[1]) < norm(a - seg.back()[1])) {
      std::swap(a, b);
    }
    seg.push_back({a, b});
  }
  // The corner polyline: the first start, a corner at each junction, the last end.
  std::vector<Vec3> c = {seg.front()[0]};
  std::vector<double> radius = {chain.front().radius_mm};  // the narrower vessel at each corner
  for (std::size_t k = 0; k + 1 < seg.size(); ++k) {
    const double reach = norm(seg[k][1] - seg[k + 1][0]) +
                         2.0 * std::max(chain[k].radius_mm, chain[k + 1].radius_mm);
    c.push_back(detail::corner(seg[k][0], seg[k][1], seg[k + 1][0], seg[k + 1][1], reach));
    radius.push_back(std::min(chain[k].radius_mm, chain[k + 1].radius_mm));
  }
  c.push_back(seg.back()[1]);
  // Fillets: tangent length t = R tan(theta/2), R limited by the deviation rule, and t by the
  // legs (half a leg where a fillet takes the other half, the whole of an end leg).
  const std::size_t n = c.size();
  std::vector<double> leg(n - 1), t(n, 0.0), r(n, 0.0), theta(n, 0.0);
  for (std::size_t i = 0; i + 1 < n; ++i) {
    leg[i] = norm(c[i + 1] - c[i]);
    if (leg[i] < 1e-6)
      throw std::invalid_argument("vessels: label " +
                                  std::to_string(chain[std::min(i, chain.size() - 1)].label) +
                                  " meets the next one at its own end");
  }
  VesselPath out;
  for (std::size_t i = 1; i + 1 < n; ++i) {
    const Vec3 d0 = unit(c[i] - c[i - 1]), d1 = unit(c[i + 1] - c[i]);
    theta[i] = std::acos(std::clamp(dot(d0, d1), -1.0, 1.0));
    const std::string where = "vessels: labels " + std::to_string(chain[i - 1].label) + " and " +
                              std::to_string(chain[i].label);
    if (theta[i] > M_PI * 170.0 / 180.0)
      throw std::invalid_argument(where + " turn back on each other (a joint of " +
                                  std::to_string(int(theta[i] * 180.0 / M_PI)) + " degrees)");
    if (theta[i] < 1e-9) continue;
    const double half = std::tan(theta[i] / 2.0);
    double rr =
        std::min(o.max_fillet_mm, o.deviation_share * radius[i] / (1.0 - std::cos(theta[i] / 2.0)));
    const double t_max =
        std::min(i == 1 ? leg[0] : 0.5 * leg[i - 1], i + 2 == n ? leg[i] : 0.5 * leg[i]);
    rr = std::min(rr, t_max / half);
    if (rr < 2.0 * kMaxTubeRadiusMm)
      throw std::invalid_argument(where + " meet too sharply for a device (a fillet of " +
                                  std::to_string(rr) + " mm fits)");
    r[i] = rr;
    t[i] = rr * half;
    out.fillet_mm.push_back(rr);
  }
  // The curve as pieces (a straight run, then the fillet at its end), sampled every step_mm.
  struct Piece {
    Vec3 p0{}, p1{};          // a line from p0 to p1, or an arc's ends
    Vec3 centre{}, n{}, d{};  // arc: p(phi) = centre - R n cos(phi) + R d sin(phi)
    double radius = 0, length = 0;
  };
  std::vector<Piece> pieces;
  Vec3 at = c[0];
  for (std::size_t i = 1; i < n; ++i) {
    const Vec3 d0 = unit(c[i] - c[i - 1]);
    const Vec3 end = c[i] - t[i] * d0;
    if (norm(end - at) > 1e-9) pieces.push_back({at, end, {}, {}, {}, 0.0, norm(end - at)});
    at = end;
    if (r[i] > 0) {
      const Vec3 d1 = unit(c[i + 1] - c[i]);
      const Vec3 nn = unit(d1 - dot(d1, d0) * d0);
      Piece arc;
      arc.p0 = end;
      arc.p1 = c[i] + t[i] * d1;
      arc.radius = r[i];
      arc.n = nn;
      arc.d = d0;
      arc.centre = end + r[i] * nn;
      arc.length = r[i] * theta[i];
      pieces.push_back(arc);
      at = arc.p1;
    }
  }
  double total = 0;
  for (const Piece& p : pieces) total += p.length;
  out.length_mm = total;
  const int samples = std::max(1, int(std::round(total / o.step_mm)));
  const double ds = total / samples;  // a whole number of equal steps
  out.step_mm = ds;
  std::size_t k = 0;
  double s0 = 0;  // arc length where pieces[k] starts
  for (int m = 0; m <= samples; ++m) {
    const double s = m == samples ? total : m * ds;
    while (k + 1 < pieces.size() && s > s0 + pieces[k].length) s0 += pieces[k++].length;
    const Piece& p = pieces[k];
    const double u = std::clamp((s - s0) / p.length, 0.0, 1.0);
    if (p.radius == 0) {
      out.points.push_back(detail::lerp(p.p0, p.p1, u));
    } else {
      const double phi = u * p.length / p.radius;
      out.points.push_back(p.centre + (-p.radius * std::cos(phi)) * p.n +
                           (p.radius * std::sin(phi)) * p.d);
    }
  }
  return out;
}

// The part of a path from arc length s0 to s1 (clamped to it), as device points: the samples
// between, the ends interpolated. No piece shorter than half a step at either end (a sample
// that near an end is left out), so a bend's rule holds at the tip as along the rest.
inline std::vector<Vec3> path_between(const VesselPath& vp, double s0, double s1) {
  const std::vector<Vec3>& path = vp.points;
  const double step_mm = vp.step_mm;
  std::vector<Vec3> out;
  if (path.size() < 2) return out;
  const double total = step_mm * double(path.size() - 1);
  s0 = std::clamp(s0, 0.0, total);
  s1 = std::clamp(s1, 0.0, total);
  if (s1 - s0 < 1e-3) return out;
  auto at = [&](double s) {
    const double x = s / step_mm;
    const std::size_t i = std::min(path.size() - 2, std::size_t(x));
    return detail::lerp(path[i], path[i + 1], x - double(i));
  };
  out.push_back(at(s0));
  const double margin = 0.5 * step_mm;
  for (std::size_t i = std::size_t(std::ceil(s0 / step_mm)); i < path.size(); ++i) {
    const double s = step_mm * double(i);
    if (s >= s1 - margin) break;
    if (s > s0 + margin) out.push_back(path[i]);
  }
  out.push_back(at(s1));
  return out;
}

}  // namespace fluoro::trainer
