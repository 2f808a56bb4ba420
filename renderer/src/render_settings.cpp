// The GL-free part of renderer.h: method and format names, default steps, InvalidSetting.
#include <string>

#include "fluoro/renderer/renderer.h"

namespace fluoro {

InvalidSetting::InvalidSetting(std::string field, const std::string& message)
    : std::invalid_argument(message), field_(std::move(field)) {
  const std::string prefix = field_ + ": ";
  reason_ =
      message.compare(0, prefix.size(), prefix) == 0 ? message.substr(prefix.size()) : message;
}

const char* to_string(Method m) {
  switch (m) {
    case Method::seed:
      return "seed";
    case Method::slices:
      return "slices";
    case Method::raymarch:
      return "raymarch";
    case Method::siddon:
      return "siddon";
    case Method::cpu_slices:
      return "slices-cpu";
  }
  return "?";
}

const char* to_string(TextureFormat f) {
  switch (f) {
    case TextureFormat::snorm16:
      return "snorm16";
    case TextureFormat::half16:
      return "half16";
    case TextureFormat::float32:
      return "float32";
  }
  return "?";
}

TextureFormat texture_format_from_string(const std::string& s) {
  for (TextureFormat f : {TextureFormat::snorm16, TextureFormat::half16, TextureFormat::float32})
    if (s == to_string(f)) return f;
  throw std::invalid_argument("texture format must be snorm16, half16 or float32 (got '" + s +
                              "')");
}

Method method_from_string(const std::string& s) {
  for (Method m :
       {Method::seed, Method::slices, Method::raymarch, Method::siddon, Method::cpu_slices})
    if (s == to_string(m)) return m;
  throw InvalidSetting(
      "method",
      "method must be one of seed, slices, raymarch, siddon, slices-cpu (got '" + s + "')");
}

double default_step(Method m) {
  switch (m) {
    case Method::raymarch:
      return 0.5;  // see docs/PHYSICS.md: the accuracy study
    case Method::slices:
    case Method::cpu_slices:
      return 1.0;
    default:
      return 0.0;
  }
}

}  // namespace fluoro
