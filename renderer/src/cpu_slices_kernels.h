// Private: the interior-slab kernels of the CPU slice-stack method, which cpu_slices.cpp drives:
// one ray at a time (cpu_slices_ray.cpp: portable, and AVX2) and eight rays of a row at a time
// (cpu_slices_tile.cpp: AVX-512). The vector kernels' declarations carry the target attributes
// of their definitions: in C++ GCC takes a declaration with another target for another version.
#pragma once

#include <cstddef>
#include <cstdint>

namespace fluoro::detail {

struct Strides {
  std::ptrdiff_t a, b, c;  // element strides of the stack axis and the two in-plane axes
};

// One ray's `count` whole slabs (cpu_slices_ray.cpp): portable, and with AVX2 gathers (`last`:
// the volume's last voxel, which no gather may pass).
float interior_water_scalar(const std::int16_t* hu, Strides sd, int first, int count, float xa0,
                            float h, float xb, float xc, float dxb, float dxc, int na, int nb,
                            int nc, float w0, float w1);
__attribute__((target("avx2,fma"))) float interior_water_avx2(
    const std::int16_t* hu, const std::int16_t* last, Strides sd, int count, float xa0, float h,
    float xb, float xc, float dxb, float dxc, int na, int nb, int nc, float w0, float w1);

// Where plane k reads the stack axis: the offset of its lower voxel slice, and the weight of
// the upper one (the same for every ray).
struct PlaneAt {
  std::ptrdiff_t offset;
  float fa;
};

struct Tile {
  int first = 0, last = -1;        // the planes any lane needs
  alignas(32) int a[8], b[8];      // each lane's interior planes (a > b: none)
  alignas(32) float pb[8], pc[8];  // in-plane position (B, C) at plane `first`
  alignas(32) float db[8], dc[8];  // ... and its change per plane
};

// Eight rays' interior slabs, plane by plane (cpu_slices_tile.cpp): interior_water_tile where an
// in-plane axis is x (stride 1), interior_water_tile_across_x where the stack axis is.
__attribute__((target("avx2,fma,avx512f,avx512bw,avx512vl"))) void interior_water_tile(
    const std::int16_t* hu, std::size_t size, Strides sd, bool x_is_c, int nb, int nc,
    const PlaneAt* planes, float w0, float w1, const Tile& t, float* out);
__attribute__((target("avx2,fma,avx512f,avx512bw,avx512vl"))) void interior_water_tile_across_x(
    const std::int16_t* hu, Strides sd, int nb, int nc, const PlaneAt* planes, float w0, float w1,
    const Tile& t, float* out);

}  // namespace fluoro::detail
