// What a render is turned into for people and files: quantities, the display mapping, PNG
// frames in memory (libpng, image_io.cpp) and image files (OpenImageIO, image_files.cpp).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "fluoro/renderer/image.h"

namespace fluoro {

enum class Quantity { line_integral, intensity, display };
Quantity quantity_from_string(const std::string& s);  // throws std::invalid_argument

struct DisplayOptions {
  bool radiograph = false;  // false: fluoroscopy look (attenuating = dark); true: inverted
  int bits = 8;             // 8 or 16
  // Window on the line integral p (log of the intensity). Both 0: automatic, from 0 (air) to
  // the 99.5th percentile of p over pixels whose ray met the volume.
  double window_lo = 0.0, window_hi = 0.0;
};

// The window on p a display uses: o's, or the automatic one (both 0) for this image.
struct DisplayWindow {
  double lo, hi;
};
DisplayWindow display_window(const Image& line_integral, const DisplayOptions& o);
// Display grey levels in [0, 1] from line integrals.
Image display_image(const Image& line_integral, const DisplayOptions& o);
// Grey levels in [0, 1] as 16-bit values (0..65535, rounded): raw16 frames, recorded runs.
std::vector<std::uint16_t> display_u16(const Image& display);
Image intensity_image(const Image& line_integral);  // I/I0 = exp(-p)

// .png (display only, 8 or 16 bit), .tif / .tiff and .exr (float32 single channel for
// line-integral and intensity; 8/16-bit for display). Throws std::runtime_error naming the file.
void write_image(const std::string& path, const Image& line_integral, Quantity q,
                 const DisplayOptions& o);
// A single-channel image file's first channel as float (what write_image wrote as float32:
// `fluoro render --quantity line-integral` gives p back). Throws std::runtime_error naming the
// file.
Image read_image(const std::string& path);

// A display image (grey levels in [0, 1], display_image()) as PNG file bytes in memory, 8 or
// 16 bit grey, fast compression (for streaming).
std::vector<unsigned char> encode_png(const Image& display, int bits);

}  // namespace fluoro
