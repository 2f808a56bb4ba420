// The slice-stack integral of the `slices` GPU method, computed natively on the CPU: each ray
// visits the planes of the stack in order, weighting mu at its crossing by the length of the
// ray inside that plane's slab and inside the box. A ray's planes lie in a thin sheet of the
// volume that stays in cache (the shear-warp idea without the warp), and along a plane's axis
// the position is affine in the plane index, so 8 planes vectorise as one step.
// Rays are spread over all cores by detector row.
// The interior slabs' kernels are in cpu_slices_ray.cpp and cpu_slices_tile.cpp.
#include "cpu_slices.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>

#include "cpu_slices_kernels.h"
#include "fluoro/renderer/reference.h"
#include "parallel.h"

namespace fluoro::detail {
namespace {

// mu of an interpolated HU value: the water law in arithmetic, other models through the
// per-HU table with linear interpolation (piecewise linear between integer HU, like the LUT).
struct Mu {
  bool linear;
  float w0, w1;  // mu = max(0, w0 + w1 * HU)
  const MuTable* table;
  float operator()(float hu) const {
    if (linear) return std::max(0.0f, w0 + w1 * hu);
    const float f = std::floor(hu);
    const auto h0 = std::int16_t(std::clamp(f, -32768.0f, 32766.0f));
    const float m0 = float((*table)(h0)), m1 = float((*table)(std::int16_t(h0 + 1)));
    return m0 + (hu - f) * (m1 - m0);
  }
};

}  // namespace

SliceStack slice_stack(const VolumeGrid& g, const Projection& p, double step) {
  SliceStack s;
  for (int a = 1; a < 3; ++a)
    if (std::abs(glm::dot(g.direction[a], p.d)) > std::abs(glm::dot(g.direction[s.axis], p.d)))
      s.axis = a;
  const int gaps = std::max(1, int(std::ceil(g.dims[s.axis] / step - 1e-9)));
  s.spacing = double(g.dims[s.axis]) / gaps;
  s.planes = gaps + 1;
  return s;
}

namespace {

// render_cpu_slices into `img` (the detector's size): only the pixels `cast` marks (all
// without), the others left as they are.
void cpu_slices_into(const Volume& v, const Projection& p, const Attenuation& att,
                     const SliceStack& st, const Motion* motion,
                     const std::vector<std::uint8_t>* cast, CpuSlicesKernel kernel, Image& img) {
  if (motion && !motion->active()) motion = nullptr;
  const VolumeGrid& g = v.grid;
  const int A = st.axis, B = (A + 1) % 3, C = (A + 2) % 3;
  const glm::ivec3 n = g.dims;
  const std::ptrdiff_t stride[3] = {1, n.x, std::ptrdiff_t(n.x) * n.y};
  const Strides sd{stride[A], stride[B], stride[C]};
  // The per-HU table (512 KB) only for models the shader-style arithmetic cannot express:
  // the water law, the common case, allocates nothing per frame.
  const bool linear = att.model() == Attenuation::Model::water_linear;
  std::optional<MuTable> table;
  if (!linear) table.emplace(att);
  const Mu mu{linear, float(att.mu_water()), float(att.mu_water() / 1000.0),
              table ? &*table : nullptr};
  const glm::dmat3 inv = glm::inverse(g.index_to_lps_linear());
  const glm::dvec3 s = g.lps_to_index(p.source);
  const double h = st.spacing;
  const std::int16_t* hu = v.hu.data();
  const int nb = n[B], nc = n[C], na = n[A];
  const std::int16_t* last = hu + v.hu.size() - 1;
  // 32-bit gather offsets: volumes under 2^31 voxels (2048 x 1024 x 1024) on AVX2 machines.
  static const bool cpu_has_avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  const bool use_avx2 = cpu_has_avx2 && v.hu.size() < (std::size_t(1) << 31);

  // HU of the volume at plane position xa (index coordinate along A) and in-plane (xb, xc),
  // clamped to the voxel-centre range like GL_CLAMP_TO_EDGE; padding reads as -1024.
  auto static_sample = [&](double xa, double xb, double xc) -> float {
    auto split = [](double x, int len, int& i0, float& f) {
      const double c = std::clamp(x, 0.0, double(len - 1));
      i0 = std::min(int(c), std::max(len - 2, 0));
      f = float(c - i0);
    };
    int ib, ic;
    float fb, fc;
    split(xb, nb, ib, fb);
    split(xc, nc, ic, fc);
    const std::ptrdiff_t db = nb > 1 ? sd.b : 0, dc = nc > 1 ? sd.c : 0;
    auto plane = [&](int ia) {
      const std::int16_t* q = hu + ia * sd.a + ib * sd.b + ic * sd.c;
      auto at = [&](std::ptrdiff_t o) { return float(std::max(q[o], kHuAirClamp)); };
      const float c0 = at(0) + fb * (at(db) - at(0));
      const float c1 = at(dc) + fb * (at(dc + db) - at(dc));
      return c0 + fc * (c1 - c0);
    };
    int ia;
    float fa;
    split(xa, na, ia, fa);
    const float h0 = plane(ia);
    return na > 1 ? h0 + fa * (plane(ia + 1) - h0) : h0;
  };
  // With motion, the index point (in A, B, C order) moved through the field first.
  const glm::dmat3 i2mm = g.index_to_lps_linear();
  auto sample = [&](double xa, double xb, double xc) -> float {
    if (!motion) return static_sample(xa, xb, xc);
    glm::dvec3 x;
    x[A] = xa, x[B] = xb, x[C] = xc;
    const glm::dvec3 w = x + inv * motion->backward_mm(g.origin + i2mm * x);
    return static_sample(w[A], w[B], w[C]);
  };

  const bool fast = mu.linear && na > 1 && nb > 1 && nc > 1 && !motion;
  // A ray's set-up: where it enters and leaves the box, its partial end slabs (summed here),
  // and its interior planes, whose in-plane positions are affine in the plane index.
  struct Ray {
    double sum = 0.0;     // the end slabs
    double weight = 0.0;  // the interior sum of mu times this: its slabs' length in t
    double length = 0.0;  // source to pixel, mm
    int a = 1, b = 0;     // the interior planes (a > b: none)
    double pb = 0.0, pc = 0.0, db = 0.0, dc = 0.0;  // (B, C) at plane 0, and per plane
  };
  auto set_up = [&](int i, int j, Ray& r) {
    r = Ray{};
    const glm::dvec3 pix_mm = p.pixel_centre(i, j);
    const glm::dvec3 dl = inv * (pix_mm - g.origin) - s;  // source -> pixel, index space
    if (std::abs(dl[A]) < 1e-12) return;
    r.length = glm::length(pix_mm - p.source);
    // The line first, for rays that miss too: a tile's lanes stay in order along x.
    // (Reciprocals, not divisions: a dozen divisions per ray cost a tenth of the frame.)
    const double rA = 1.0 / dl[A];
    const double dtc = h * rA;  // t from one plane to the next
    const double t_0 = (-0.5 - s[A]) * rA;
    r.pb = s[B] + t_0 * dl[B], r.pc = s[C] + t_0 * dl[C];
    r.db = dtc * dl[B], r.dc = dtc * dl[C];
    double t0 = 0.0, t1 = 1.0;
    for (int a = 0; a < 3; ++a) {
      const double lo = -0.5, hi = n[a] - 0.5;
      if (dl[a] == 0.0) {
        if (s[a] < lo || s[a] > hi) return;
      } else {
        const double ra = 1.0 / dl[a];
        double ta = (lo - s[a]) * ra, tb = (hi - s[a]) * ra;
        if (ta > tb) std::swap(ta, tb);
        t0 = std::max(t0, ta);
        t1 = std::min(t1, tb);
      }
    }
    if (t1 <= t0) return;
    // Plane k sits at xa = -0.5 + k h; its slab spans h along A, i.e. dt = h/|dl_A|.
    const double xa0 = s[A] + t0 * dl[A], xa1 = s[A] + t1 * dl[A];
    const int k_lo = std::max(0, int(std::floor((std::min(xa0, xa1) + 0.5) / h)) - 1);
    const int k_hi = std::min(st.planes - 1, int(std::ceil((std::max(xa0, xa1) + 0.5) / h)) + 1);
    const double half_dt = 0.5 * std::abs(dtc);
    auto plane_t = [&](int k) { return t_0 + k * dtc; };
    auto full = [&](int k) {  // the plane's whole slab lies inside [t0, t1]
      const double tc = plane_t(k);
      return tc - half_dt >= t0 && tc + half_dt <= t1;
    };
    // Partial slabs at the ends (entry and exit faces, a source inside the box): exact
    // overlap weights, general sampling.
    auto edge = [&](int k) {
      const double tc = plane_t(k);
      const double w = std::min(t1, tc + half_dt) - std::max(t0, tc - half_dt);
      if (w <= 0.0) return;
      const double t = std::clamp(tc, t0, t1);
      r.sum += w * mu(sample(s[A] + t * dl[A], s[B] + t * dl[B], s[C] + t * dl[C]));
    };
    int a = k_lo, b = k_hi;
    while (a <= b && !full(a)) edge(a++);
    while (b >= a && !full(b)) edge(b--);
    r.a = a, r.b = b;
    r.weight = 2.0 * half_dt;
  };
  // The interior of one ray: whole slabs, positions linear in k. Single precision from here:
  // the in-plane coordinates stay below 2^13 voxels, far inside float's exact range.
  auto interior = [&](const Ray& r) -> double {
    if (r.a > r.b) return 0.0;
    const float xb = float(r.pb + r.a * r.db), xc = float(r.pc + r.a * r.dc);
    const float dxb = float(r.db), dxc = float(r.dc);
    const float xa = float(-0.5 + r.a * h), fh = float(h);
    float acc = 0.0f;
    if (fast) {
      const int count = r.b - r.a + 1;
      acc = use_avx2 ? interior_water_avx2(hu, last, sd, count, xa, fh, xb, xc, dxb, dxc, na, nb,
                                           nc, mu.w0, mu.w1)
                     : interior_water_scalar(hu, sd, 0, count, xa, fh, xb, xc, dxb, dxc, na, nb, nc,
                                             mu.w0, mu.w1);
    } else {
      // Positions from k, not summed up plane by plane (float steps drift by 1e-3 voxel
      // over a few hundred planes, visible at a bone's edge).
      for (int k = r.a; k <= r.b; ++k)
        acc += mu(sample(-0.5 + k * h, r.pb + k * r.db, r.pc + k * r.dc));
    }
    return double(acc);
  };
  // Eight rays at a time where the machine has AVX-512 (BW, VL).
  const bool tiles =
      fast && use_avx2 && cpu_slices_tiles_available() && kernel != CpuSlicesKernel::per_ray;
  std::vector<PlaneAt> planes;
  if (tiles) {
    planes.resize(std::size_t(st.planes));
    for (int k = 0; k < st.planes; ++k) {
      // As the per-ray loop: the position in float, clamped to the voxel centres.
      float ca = float(-0.5 + k * h);
      ca = std::clamp(ca, 0.0f, float(na - 1));
      const int ia = std::min(int(ca), na - 2);
      planes[std::size_t(k)] = {std::ptrdiff_t(ia) * sd.a, ca - float(ia)};
    }
  }

  parallel_for(img.rows, [&](int j) {
    const std::uint8_t* wanted = cast ? cast->data() + std::size_t(j) * img.cols : nullptr;
    // This row's rays, in detector order.
    std::vector<int> columns;
    columns.reserve(std::size_t(img.cols));
    for (int i = 0; i < img.cols; ++i)
      if (!wanted || wanted[i]) columns.push_back(i);
    Ray ray[8];
    for (std::size_t first = 0; first < columns.size(); first += 8) {
      const int lanes = int(std::min<std::size_t>(8, columns.size() - first));
      for (int l = 0; l < lanes; ++l) set_up(columns[first + std::size_t(l)], j, ray[l]);
      float acc[8] = {};
      if (tiles) {
        Tile t;
        t.first = std::numeric_limits<int>::max();
        for (int l = 0; l < 8; ++l) {
          // Spare lanes repeat the last ray's line with no planes: x stays monotonic.
          const Ray& r = ray[std::min(l, lanes - 1)];
          t.a[l] = l < lanes ? r.a : 1, t.b[l] = l < lanes ? r.b : 0;
          if (t.a[l] <= t.b[l])
            t.first = std::min(t.first, t.a[l]), t.last = std::max(t.last, t.b[l]);
        }
        if (t.first <= t.last) {
          for (int l = 0; l < 8; ++l) {
            const Ray& r = ray[std::min(l, lanes - 1)];
            t.pb[l] = float(r.pb + t.first * r.db), t.pc[l] = float(r.pc + t.first * r.dc);
            t.db[l] = float(r.db), t.dc[l] = float(r.dc);
          }
          if (sd.a == 1)
            interior_water_tile_across_x(hu, sd, nb, nc, planes.data(), mu.w0, mu.w1, t, acc);
          else
            interior_water_tile(hu, v.hu.size(), sd, sd.c == 1, nb, nc, planes.data(), mu.w0, mu.w1,
                                t, acc);
        }
      }
      for (int l = 0; l < lanes; ++l) {
        const Ray& r = ray[l];
        const double in = tiles ? double(acc[l]) : interior(r);
        img.at(columns[first + std::size_t(l)], j) = (r.sum + in * r.weight) * r.length;
      }
    }
  });
}

}  // namespace

Image render_cpu_slices(const Volume& v, const Projection& p, const Attenuation& att,
                        const SliceStack& st, const Motion* motion,
                        const std::vector<std::uint8_t>* cast, CpuSlicesKernel kernel) {
  Image img(p.detector.cols, p.detector.rows);
  cpu_slices_into(v, p, att, st, motion, cast, kernel, img);
  return img;
}

namespace {

// The first rays' positions along one axis: every other pixel, and the last one, so that every
// pixel lies on or between two of them.
std::vector<int> first_rays(int n) {
  std::vector<int> at;
  for (int i = 0; i < n; i += 2) at.push_back(i);
  if (at.back() != n - 1) at.push_back(n - 1);
  return at;
}

}  // namespace

// Two passes. The first casts the rays at (xs[a], ys[b]). A cell between four of them is
// smooth when its corners' second differences along x and along y (over the first rays'
// grid, so about 4 px^2 times the image's curvature) add to at most 8 * tolerance * max(p,
// 0.05): bilinear interpolation's error at the cell's centre is about h^2 |f''| / 8 along
// each axis. The second pass casts the rest of every cell that is not smooth.
Image render_cpu_slices_refined(const Volume& v, const Projection& p, const Attenuation& att,
                                const SliceStack& st, const Motion* motion, double tolerance,
                                double* cast_share) {
  const int cols = p.detector.cols, rows = p.detector.rows;
  // A second difference needs three first rays along each axis: smaller detectors cast all.
  if (cols < 5 || rows < 5) {
    if (cast_share) *cast_share = 1.0;
    return render_cpu_slices(v, p, att, st, motion);
  }
  const std::vector<int> xs = first_rays(cols), ys = first_rays(rows);
  const int nx = int(xs.size()), ny = int(ys.size());
  std::vector<std::uint8_t> cast(std::size_t(cols) * rows, 0);
  for (int y : ys)
    for (int x : xs) cast[std::size_t(y) * cols + x] = 1;
  Image img = render_cpu_slices(v, p, att, st, motion, &cast);
  auto first = [&](int a, int b) { return img.at(xs[std::size_t(a)], ys[std::size_t(b)]); };
  // |second difference| at each first ray, along x and y (0 at the grid's ends: the
  // neighbouring cell's inner corners cover it).
  std::vector<double> dxx(std::size_t(nx) * ny, 0.0), dyy(std::size_t(nx) * ny, 0.0);
  for (int b = 0; b < ny; ++b)
    for (int a = 0; a < nx; ++a) {
      const std::size_t k = std::size_t(b) * nx + a;
      if (a > 0 && a < nx - 1)
        dxx[k] = std::abs(first(a - 1, b) - 2 * first(a, b) + first(a + 1, b));
      if (b > 0 && b < ny - 1)
        dyy[k] = std::abs(first(a, b - 1) - 2 * first(a, b) + first(a, b + 1));
    }
  std::vector<std::uint8_t> smooth(std::size_t(nx - 1) * std::max(ny - 1, 0), 0);
  std::fill(cast.begin(), cast.end(), 0);
  std::size_t second = 0;
  for (int b = 0; b + 1 < ny; ++b)
    for (int a = 0; a + 1 < nx; ++a) {
      double cx = 0, cy = 0, top = 0.05;
      for (int db = 0; db < 2; ++db)
        for (int da = 0; da < 2; ++da) {
          const std::size_t k = std::size_t(b + db) * nx + a + da;
          cx = std::max(cx, dxx[k]);
          cy = std::max(cy, dyy[k]);
          top = std::max(top, first(a + da, b + db));
        }
      if (cx + cy <= 8 * tolerance * top) {
        smooth[std::size_t(b) * (nx - 1) + a] = 1;
        continue;
      }
      for (int y = ys[std::size_t(b)]; y <= ys[std::size_t(b) + 1]; ++y)
        for (int x = xs[std::size_t(a)]; x <= xs[std::size_t(a) + 1]; ++x) {
          const bool cast_first = (y == ys[std::size_t(b)] || y == ys[std::size_t(b) + 1]) &&
                                  (x == xs[std::size_t(a)] || x == xs[std::size_t(a) + 1]);
          if (!cast_first && !cast[std::size_t(y) * cols + x]) {
            cast[std::size_t(y) * cols + x] = 1;
            ++second;
          }
        }
    }
  cpu_slices_into(v, p, att, st, motion, &cast, CpuSlicesKernel::best, img);
  // The smooth cells' inner pixels, bilinear from their corners (a pixel on the edge of a
  // cell that was cast keeps its ray).
  for (int b = 0; b + 1 < ny; ++b)
    for (int a = 0; a + 1 < nx; ++a) {
      if (!smooth[std::size_t(b) * (nx - 1) + a]) continue;
      const int x0 = xs[std::size_t(a)], x1 = xs[std::size_t(a) + 1];
      const int y0 = ys[std::size_t(b)], y1 = ys[std::size_t(b) + 1];
      const double c00 = first(a, b), c10 = first(a + 1, b), c01 = first(a, b + 1),
                   c11 = first(a + 1, b + 1);
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) {
          const std::size_t k = std::size_t(y) * cols + x;
          const bool is_first = (y == y0 || y == y1) && (x == x0 || x == x1);
          if (is_first || cast[k]) continue;
          const double fx = x1 > x0 ? double(x - x0) / (x1 - x0) : 0.0;
          const double fy = y1 > y0 ? double(y - y0) / (y1 - y0) : 0.0;
          const double top = c00 + fx * (c10 - c00), bottom = c01 + fx * (c11 - c01);
          img.px[k] = top + fy * (bottom - top);
        }
    }
  if (cast_share) *cast_share = double(std::size_t(nx) * ny + second) / (double(cols) * rows);
  return img;
}

}  // namespace fluoro::detail
