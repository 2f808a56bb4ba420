#include "support/renderer.h"

#include <cstdio>
#include <cstdlib>
#include <random>

namespace fluoro::test {

Renderer& renderer() {
  static Renderer r;
  return r;
}

std::string data_dir() {
  if (const char* d = std::getenv("FLUORO_DATA_DIR"); d && *d) return d;
  return FLUORO_DATA_DIR_DEFAULT;
}

std::shared_ptr<Volume> uniform_volume(glm::ivec3 dims, glm::dvec3 spacing, std::int16_t hu) {
  auto v = std::make_shared<Volume>();
  v->name = "uniform";
  v->grid.dims = dims;
  v->grid.spacing = spacing;
  v->hu.assign(v->grid.voxel_count(), hu);
  return v;
}

std::shared_ptr<Volume> random_volume(glm::ivec3 dims, glm::dvec3 spacing, int lo, int hi,
                                      unsigned seed) {
  auto v = uniform_volume(dims, spacing, 0);
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> d(lo, hi);
  for (auto& h : v->hu) h = std::int16_t(d(rng));
  v->name = "random";
  return v;
}

Projection projection(double primary, double secondary, int pixels, glm::dvec3 iso, double sid,
                      double sod, double det_mm) {
  CArmPose pose;
  pose.primary_deg = primary;
  pose.secondary_deg = secondary;
  pose.sid_mm = sid;
  pose.sod_mm = sod;
  Detector det{det_mm, det_mm, pixels, pixels};
  return Projection::from(pose, det, iso);
}

void print(const std::string& what, const ErrorStats& e) {
  std::printf("  %-40s mean %.3e  p99 %.3e  max %.3e  relRMS %.3e  rays %ld\n", what.c_str(),
              e.mean_rel, e.p99_rel, e.max_rel, e.rel_rms, e.rays);
}

ErrorStats measure(const std::string& what, const Image& a, const Image& ref) {
  const ErrorStats e = compare(a, ref);
  print(what, e);
  return e;
}

}  // namespace fluoro::test
