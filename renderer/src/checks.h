// Argument checks shared by the detector chain's sources (detector.cpp, scatter.cpp): each
// names the field it refuses.
#pragma once

#include <cmath>
#include <stdexcept>
#include <string>

namespace fluoro::detail {

// v finite and within (0, hi], or std::invalid_argument naming `field`.
inline void positive(const char* field, double v, double hi) {
  if (!std::isfinite(v) || v <= 0 || v > hi)
    throw std::invalid_argument(std::string(field) + " must be within (0, " + std::to_string(hi) +
                                "] (got " + std::to_string(v) + ")");
}

}  // namespace fluoro::detail
