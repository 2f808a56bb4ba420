// One way to call xraylib: its error object becomes a std::runtime_error naming what was asked
// ("xraylib: Water, Liquid: ..."). Only the renderer's physics files include xraylib.
#pragma once

#include <stdexcept>
#include <string>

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

}  // namespace fluoro::detail
