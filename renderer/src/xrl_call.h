// One way to call xraylib: its error object becomes a std::runtime_error naming what was asked
// ("xraylib: Water, Liquid: ..."). Only the renderer's physics files include xraylib.
#pragma once

#include <map>
#include <mutex>
#include <stdexcept>
#include <string>
#include <tuple>

#include <xraylib/xraylib.h>

namespace fluoro::detail {

template <class F, class... Args>
auto xrl_call(const std::string& what, F f, Args... args) {
  xrl_error* err = nullptr;
  const auto v = f(args..., &err);
  if (err) {
    const std::string msg = err->message;
    xrl_clear_error(&err);
    throw std::runtime_error("xraylib: " + what + ": " + msg);
  }
  return v;
}

// A compound's cross section (CS_Total_CP, CS_Energy_CP, ...: cm^2/g) at kev, remembered.
// xraylib 4.1 leaks on every such call with a NIST name ("Water, Liquid"): its formula parser
// tries the name first and drops what it allocated (about 32 bytes a call). A session asks at
// each bin of its spectra (175 calls when it is created), so the leak was what every session
// left behind (5.6 KiB; issue 31's churn). The memo holds the few names and energy grids
// asked (at most kMaxRemembered values; past that, asked each time).
using CompoundCs = double (*)(const char*, double, xrl_error**);
inline double xrl_compound(CompoundCs f, const std::string& compound, double kev) {
  constexpr std::size_t kMaxRemembered = 1 << 16;
  static std::mutex mutex;
  static std::map<std::tuple<CompoundCs, std::string, double>, double> remembered;
  const auto key = std::make_tuple(f, compound, kev);
  {
    std::lock_guard lock(mutex);
    if (const auto it = remembered.find(key); it != remembered.end()) return it->second;
  }
  const double v = xrl_call(compound, f, compound.c_str(), kev);
  std::lock_guard lock(mutex);
  if (remembered.size() < kMaxRemembered) remembered.emplace(key, v);
  return v;
}

}  // namespace fluoro::detail
