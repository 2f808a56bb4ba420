// Helpers shared by the tests: one GL renderer per test process, the data folder, volumes
// built in code.
#pragma once

#include <memory>
#include <string>

#include "fluoro/renderer/compare.h"
#include "fluoro/renderer/geometry.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/renderer.h"
#include "fluoro/renderer/volume.h"

namespace fluoro::test {

Renderer& renderer();    // created on first use, on the test thread (it owns the context)
std::string data_dir();  // $FLUORO_DATA_DIR, else ../shared/data beside the checkout

// A volume of constant HU, identity direction, origin at voxel (0,0,0) = LPS origin.
std::shared_ptr<Volume> uniform_volume(glm::ivec3 dims, glm::dvec3 spacing, std::int16_t hu);
// Deterministic pseudo-random HU in [lo, hi].
std::shared_ptr<Volume> random_volume(glm::ivec3 dims, glm::dvec3 spacing, int lo, int hi,
                                      unsigned seed);

Projection projection(double primary, double secondary, int pixels, glm::dvec3 iso,
                      double sid = 1100, double sod = 750, double det_mm = 300);

// The thorax phantom voxelized at `dims` and held on the test process's renderer.
struct PhantomScene {
  Phantom ph = Phantom::thorax();
  std::shared_ptr<Volume> v;
  int id = 0;
  explicit PhantomScene(glm::ivec3 dims, glm::dvec3 spacing = glm::dvec3(0)) {
    v = std::make_shared<Volume>(ph.voxelize(Phantom::grid(dims, spacing)));
    id = renderer().add_volume(v);
  }
  ~PhantomScene() { renderer().remove_volume(id); }
};

void print(const std::string& what, const ErrorStats& e);
// compare(a, ref), printed under `what` so the log carries every measured error.
ErrorStats measure(const std::string& what, const Image& a, const Image& ref);

}  // namespace fluoro::test
