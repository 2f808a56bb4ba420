#include "brick_grid.h"

#include <algorithm>
#include <cmath>

namespace fluoro::detail {

void mark_reach(std::vector<std::uint8_t>& raw, glm::ivec3 nb, int i, int j, int k) {
  for (int bk = std::max(k - 1, 0) / kBrick; bk <= std::min(nb.z - 1, (k + 1) / kBrick); ++bk)
    for (int bj = std::max(j - 1, 0) / kBrick; bj <= std::min(nb.y - 1, (j + 1) / kBrick); ++bj)
      for (int bi = std::max(i - 1, 0) / kBrick; bi <= std::min(nb.x - 1, (i + 1) / kBrick); ++bi)
        raw[flat_index(nb, bi, bj, bk)] = 255;
}

void mark_occupied(const Volume& v, glm::ivec3 nb, std::vector<std::uint8_t>& raw, int k0, int k1) {
  const glm::ivec3 n = v.grid.dims;
  for (int k = k0; k < k1; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i)
        if (v.at(i, j, k) > -1000) mark_reach(raw, nb, i, j, k);
}

std::vector<std::uint8_t> mark_nonzero(const std::vector<std::uint8_t>& mask, glm::ivec3 dims) {
  const glm::ivec3 nb = brick_dims(dims);
  std::vector<std::uint8_t> raw(std::size_t(nb.x) * nb.y * nb.z, 0);
  for (int k = 0; k < dims.z; ++k)
    for (int j = 0; j < dims.y; ++j)
      for (int i = 0; i < dims.x; ++i)
        if (mask[flat_index(dims, i, j, k)]) mark_reach(raw, nb, i, j, k);
  return raw;
}

std::vector<std::uint8_t> dilate(const std::vector<std::uint8_t>& raw, glm::ivec3 nb) {
  std::vector<std::uint8_t> out(raw.size(), 0);
  for (int k = 0; k < nb.z; ++k)
    for (int j = 0; j < nb.y; ++j)
      for (int i = 0; i < nb.x; ++i)
        if (raw[flat_index(nb, i, j, k)])
          for_each_neighbour(nb, i, j, k,
                             [&](int a, int b, int c) { out[flat_index(nb, a, b, c)] = 255; });
  return out;
}

VesselBox vessel_box(const std::vector<std::uint8_t>& label, glm::ivec3 n) {
  glm::ivec3 lo = n, hi(-1);
  for (int k = 0; k < n.z; ++k)
    for (int j = 0; j < n.y; ++j)
      for (int i = 0; i < n.x; ++i)
        if (label[flat_index(n, i, j, k)]) {
          lo = glm::min(lo, glm::ivec3(i, j, k));
          hi = glm::max(hi, glm::ivec3(i, j, k));
        }
  VesselBox box;
  if (hi.x < 0) return box;
  box.lo = glm::max(lo - 1, glm::ivec3(0));
  box.dims = glm::min(hi + 1, n - 1) - box.lo + 1;
  const glm::ivec3 d = box.dims;
  box.mask.resize(std::size_t(d.x) * d.y * d.z);
  for (int k = 0; k < d.z; ++k)
    for (int j = 0; j < d.y; ++j)
      for (int i = 0; i < d.x; ++i)
        box.mask[flat_index(d, i, j, k)] =
            label[flat_index(n, i + box.lo.x, j + box.lo.y, k + box.lo.z)] ? 255 : 0;
  return box;
}

std::vector<float> site_texels(const std::vector<float>& distance_mm, glm::ivec3 n,
                               const VesselBox& box) {
  const glm::ivec3 lo = box.lo, d = box.dims;
  auto full = [&](int i, int j, int k) {
    return distance_mm[flat_index(n, i + lo.x, j + lo.y, k + lo.z)];
  };
  std::vector<float> texels(std::size_t(d.x) * d.y * d.z * 2, kNeverMm);
  for (int k = 0; k < d.z; ++k)
    for (int j = 0; j < d.y; ++j)
      for (int i = 0; i < d.x; ++i) {
        float v = full(i, j, k);
        if (!std::isfinite(v))
          for_each_neighbour(d, i, j, k,
                             [&](int a, int b, int c) { v = std::min(v, full(a, b, c)); });
        const std::size_t at = flat_index(d, i, j, k);
        texels[2 * at] = box.mask[at] ? 1.0f : 0.0f;
        texels[2 * at + 1] = std::isfinite(v) ? std::min(v, kNeverMm) : kNeverMm;
      }
  return texels;
}

}  // namespace fluoro::detail
