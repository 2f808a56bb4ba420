// A vessel label's straight-line summary (vessels.h): moments in index space, the principal
// axis by Jacobi rotations, the extreme projections.
#include "fluoro/sim/vessels.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace fluoro::sim {

namespace {

// The eigenvector of the largest eigenvalue of a symmetric 3x3 matrix (cyclic Jacobi: robust for
// the repeated eigenvalues a round vessel's cross-section gives).
glm::dvec3 principal_axis(glm::dmat3 a) {
  glm::dmat3 v(1.0);
  for (int sweep = 0; sweep < 50; ++sweep) {
    const double off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    const double diag = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
    if (off <= 1e-30 * diag || off == 0.0) break;
    for (int p = 0; p < 2; ++p)
      for (int q = p + 1; q < 3; ++q) {
        if (a[p][q] == 0.0) continue;
        // The rotation in the (p, q) plane that zeroes a[p][q] (Golub and Van Loan, 8.5.2).
        const double tau = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
        const double t = std::copysign(1.0, tau) / (std::abs(tau) + std::sqrt(1.0 + tau * tau));
        const double c = 1.0 / std::sqrt(1.0 + t * t), s = t * c;
        glm::dmat3 j(1.0);
        j[p][p] = c;
        j[q][q] = c;
        j[q][p] = s;  // glm: column q, row p
        j[p][q] = -s;
        a = glm::transpose(j) * a * j;
        v = v * j;
      }
  }
  int best = 0;
  for (int k = 1; k < 3; ++k)
    if (a[k][k] > a[best][best]) best = k;
  return glm::normalize(v[best]);
}

}  // namespace

std::vector<VesselAxis> vessel_axes(const VesselMap& map) {
  const VolumeGrid& g = map.grid;
  if (map.label.size() != g.voxel_count() || map.label.empty()) return {};
  // Moments in index space: voxel centres sit at integer indices, so the sums are exact in
  // double (below 2^53 for any grid the server accepts) and the covariance loses nothing to
  // cancellation; the LPS covariance is M C M^T with M = index_to_lps_linear().
  struct Moments {
    double n = 0;
    glm::dvec3 s{0.0};
    glm::dmat3 ss{0.0};  // sum of index * index^T
  };
  std::vector<Moments> m(256);
  const int nx = g.dims.x, ny = g.dims.y, nz = g.dims.z;
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j) {
      const std::uint8_t* row = map.label.data() + (std::size_t(k) * ny + j) * nx;
      for (int i = 0; i < nx; ++i) {
        if (!row[i]) continue;
        Moments& a = m[row[i]];
        const glm::dvec3 x(i, j, k);
        a.n += 1;
        a.s += x;
        a.ss += glm::outerProduct(x, x);
      }
    }
  const glm::dmat3 lin = g.index_to_lps_linear();
  const double voxel_mm3 = std::abs(glm::determinant(lin));
  struct Axis {
    glm::dvec3 mean_index{0.0}, axis{0.0};
    glm::dvec3 w{0.0};  // the projection onto the axis, mm: dot(w, index - mean_index)
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  };
  std::vector<Axis> ax(256);
  for (int l = 1; l < 256; ++l) {
    const Moments& a = m[std::size_t(l)];
    if (a.n == 0) continue;
    const glm::dvec3 mean = a.s / a.n;
    const glm::dmat3 cov_index = a.ss / a.n - glm::outerProduct(mean, mean);
    glm::dvec3 axis = principal_axis(lin * cov_index * glm::transpose(lin));
    int big = 0;
    for (int c = 1; c < 3; ++c)
      if (std::abs(axis[c]) > std::abs(axis[big])) big = c;
    if (axis[big] < 0) axis = -axis;
    Axis& x = ax[std::size_t(l)];
    x.mean_index = mean;
    x.axis = axis;
    x.w = glm::transpose(lin) * axis;
  }
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j) {
      const std::uint8_t* row = map.label.data() + (std::size_t(k) * ny + j) * nx;
      for (int i = 0; i < nx; ++i) {
        if (!row[i]) continue;
        Axis& a = ax[row[i]];
        const double t = glm::dot(a.w, glm::dvec3(i, j, k) - a.mean_index);
        a.lo = std::min(a.lo, t);
        a.hi = std::max(a.hi, t);
      }
    }
  std::vector<VesselAxis> out;
  // A label of one voxel (or one voxel thick across the axis) still gets a finite radius: its
  // length is at least the finest spacing.
  const double min_length = std::min({g.spacing.x, g.spacing.y, g.spacing.z});
  for (int l = 1; l < 256; ++l) {
    const Moments& a = m[std::size_t(l)];
    if (a.n == 0) continue;
    const Axis& x = ax[std::size_t(l)];
    VesselAxis v;
    v.label = l;
    v.voxels = std::size_t(a.n);
    const glm::dvec3 centre = g.index_to_lps(x.mean_index);
    v.ends = {centre + x.lo * x.axis, centre + x.hi * x.axis};
    const double length = std::max(x.hi - x.lo, min_length);
    v.radius_mm = std::sqrt(a.n * voxel_mm3 / (std::numbers::pi * length));
    out.push_back(v);
  }
  return out;
}

}  // namespace fluoro::sim
