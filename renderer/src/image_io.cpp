#include "fluoro/renderer/image_io.h"

#include <algorithm>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <vector>

#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>

namespace fluoro {
namespace {

std::string lower_ext(const std::string& path) {
  const auto dot = path.find_last_of('.');
  std::string e = dot == std::string::npos ? "" : path.substr(dot);
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return std::tolower(c); });
  return e;
}

}  // namespace

Quantity quantity_from_string(const std::string& s) {
  if (s == "line-integral") return Quantity::line_integral;
  if (s == "intensity") return Quantity::intensity;
  if (s == "display") return Quantity::display;
  throw std::invalid_argument("quantity must be line-integral, intensity or display (got '" + s +
                              "')");
}

Image intensity_image(const Image& p) {
  Image out(p.cols, p.rows);
  for (std::size_t k = 0; k < p.px.size(); ++k) out.px[k] = std::exp(-p.px[k]);
  return out;
}

DisplayWindow display_window(const Image& p, const DisplayOptions& o) {
  double lo = o.window_lo, hi = o.window_hi;
  if (lo == 0.0 && hi == 0.0) {
    std::vector<double> hit;
    for (double v : p.px)
      if (v > 0.0) hit.push_back(v);
    if (!hit.empty()) {
      const std::size_t k = std::min(hit.size() - 1, std::size_t(0.995 * hit.size()));
      std::nth_element(hit.begin(), hit.begin() + k, hit.end());
      hi = hit[k];
    }
    if (hi <= lo) hi = lo + 1.0;
  }
  if (!(hi > lo)) throw std::invalid_argument("window must have hi > lo");
  return {lo, hi};
}

Image display_image(const Image& p, const DisplayOptions& o) {
  const auto [lo, hi] = display_window(p, o);
  Image out(p.cols, p.rows);
  for (std::size_t k = 0; k < p.px.size(); ++k) {
    const double g = std::clamp((p.px[k] - lo) / (hi - lo), 0.0, 1.0);
    out.px[k] = o.radiograph ? g : 1.0 - g;
  }
  return out;
}

std::vector<std::uint16_t> display_u16(const Image& display) {
  std::vector<std::uint16_t> out(display.px.size());
  for (std::size_t k = 0; k < out.size(); ++k)
    out[k] = static_cast<std::uint16_t>(std::lround(display.px[k] * 65535.0));
  return out;
}

void write_image(const std::string& path, const Image& p, Quantity q, const DisplayOptions& o) {
  const std::string ext = lower_ext(path);
  const bool png = ext == ".png";
  if (!png && ext != ".tif" && ext != ".tiff" && ext != ".exr")
    throw std::runtime_error(path + ": unsupported image type (use .png, .tif or .exr)");
  if (png && q != Quantity::display)
    throw std::runtime_error(
        path + ": PNG holds only --quantity display; use .tif or .exr for float quantities");
  if (o.bits != 8 && o.bits != 16) throw std::invalid_argument("display bits must be 8 or 16");
  const Image img = q == Quantity::display     ? display_image(p, o)
                    : q == Quantity::intensity ? intensity_image(p)
                                               : p;
  OIIO::TypeDesc type = q != Quantity::display ? OIIO::TypeDesc::FLOAT
                        : o.bits == 16         ? OIIO::TypeDesc::UINT16
                                               : OIIO::TypeDesc::UINT8;
  if (ext == ".exr" && q == Quantity::display) type = OIIO::TypeDesc::HALF;
  std::vector<float> px(img.px.begin(), img.px.end());
  auto out = OIIO::ImageOutput::create(path);
  if (!out) throw std::runtime_error(path + ": cannot create image writer: " + OIIO::geterror());
  OIIO::ImageSpec spec(img.cols, img.rows, 1, type);
  spec.attribute("Software", "fluoro");
  if (!out->open(path, spec) || !out->write_image(OIIO::TypeDesc::FLOAT, px.data()) ||
      !out->close())
    throw std::runtime_error(path + ": cannot write: " + out->geterror());
}

std::vector<unsigned char> encode_png(const Image& display, int bits) {
  if (bits != 8 && bits != 16) throw std::invalid_argument("display bits must be 8 or 16");
  std::vector<unsigned char> bytes;
  OIIO::Filesystem::IOVecOutput proxy(bytes);
  auto out = OIIO::ImageOutput::create("png");
  if (!out) throw std::runtime_error("cannot create a PNG writer: " + OIIO::geterror());
  OIIO::ImageSpec spec(display.cols, display.rows, 1,
                       bits == 16 ? OIIO::TypeDesc::UINT16 : OIIO::TypeDesc::UINT8);
  spec.attribute("png:compressionLevel", 1);  // streaming: speed over size
  std::vector<float> px(display.px.begin(), display.px.end());
  if (!out->set_ioproxy(&proxy) || !out->open("frame.png", spec) ||
      !out->write_image(OIIO::TypeDesc::FLOAT, px.data()) || !out->close())
    throw std::runtime_error("PNG encoding failed: " + out->geterror());
  return bytes;
}

}  // namespace fluoro
