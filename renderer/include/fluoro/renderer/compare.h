// Error statistics of a line-integral image against a reference image of the same size.
#pragma once

#include "fluoro/renderer/image.h"

namespace fluoro {

struct ErrorStats {
  double mean_rel = 0, p99_rel = 0, max_rel = 0;  // |a - ref| / ref over rays with ref >= floor
  double rel_rms = 0;                             // ||a - ref|| / ||ref|| over the same rays
  double max_abs = 0;                             // max |a - ref| over every pixel
  long rays = 0;                                  // rays counted in the relative figures
  bool finite = true;                             // false if a holds a NaN or an infinity
};

// floor: the smallest reference line integral counted as "a ray that hits the volume"
// (0.05 = 2.4 mm of water at 60 keV), so grazing rays with tiny p do not dominate.
ErrorStats compare(const Image& a, const Image& ref, double floor = 0.05);

}  // namespace fluoro
