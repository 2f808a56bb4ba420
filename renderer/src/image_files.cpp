// Image files (OpenImageIO), apart from image_io.cpp: only the programs that write files (the
// CLI, the benchmark) pull this object out of the renderer's archive, so fluorod, linked
// --as-needed, does not depend on OpenImageIO and its hundreds of libraries.
#include <algorithm>
#include <cctype>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <OpenImageIO/imageio.h>

#include "fluoro/renderer/image_io.h"

namespace fluoro {
namespace {

std::string lower_ext(const std::string& path) {
  const auto dot = path.find_last_of('.');
  std::string e = dot == std::string::npos ? "" : path.substr(dot);
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return std::tolower(c); });
  return e;
}

}  // namespace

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

Image read_image(const std::string& path) {
  auto in = OIIO::ImageInput::open(path);
  if (!in) throw std::runtime_error(path + ": cannot read: " + OIIO::geterror());
  const OIIO::ImageSpec& spec = in->spec();
  if (spec.width < 1 || spec.height < 1 || spec.nchannels < 1 ||
      std::size_t(spec.width) * std::size_t(spec.height) > std::size_t(8192) * 8192)
    throw std::runtime_error(path + ": not a single image of at most 8192 x 8192 pixels");
  std::vector<float> px(std::size_t(spec.width) * spec.height * spec.nchannels);
  if (!in->read_image(0, 0, 0, spec.nchannels, OIIO::TypeDesc::FLOAT, px.data()))
    throw std::runtime_error(path + ": cannot read: " + in->geterror());
  Image img(spec.width, spec.height);
  for (std::size_t k = 0; k < img.px.size(); ++k) img.px[k] = px[k * std::size_t(spec.nchannels)];
  return img;
}

}  // namespace fluoro
