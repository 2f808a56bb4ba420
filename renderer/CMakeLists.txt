add_library(fluoro_renderer
  src/adaptive_quality.cpp
  src/attenuation.cpp
  src/brick_grid.cpp
  src/spectrum.cpp
  src/contrast.cpp
  src/detector.cpp
  src/scatter.cpp
  src/detector_qa.cpp
  src/noise.cpp
  src/bends.cpp
  src/devices.cpp
  src/compare.cpp
  src/cpu_slices.cpp
  src/cpu_slices_ray.cpp
  src/cpu_slices_tile.cpp
  src/geometry.cpp
  src/image_io.cpp
  src/image_files.cpp
  src/monte_carlo.cpp
  src/motion.cpp
  src/phantom.cpp
  src/reference.cpp
  src/render_settings.cpp
  src/resample.cpp
  src/volume.cpp
  src/volume_io.cpp
  src/volume_io_checks.cpp
  src/volume_io_dicom.cpp
  src/gl/egl_context.cpp
  src/gl/contrast_textures.cpp
  src/gl/device_pass.cpp
  src/gl/gl_renderer.cpp
  src/gl/pass_common.cpp
  src/gl/pass_raymarch.cpp
  src/gl/pass_slices.cpp
  src/gl/pass_spectral.cpp
  src/gl/program.cpp
  src/gl/tables.cpp
  src/gl/targets.cpp
  src/gl/volume_textures.cpp
)
# Random123 (Debian librandom123-dev, header-only): the counter-based generator of the noise.
find_path(RANDOM123_INCLUDE_DIR Random123/philox.h REQUIRED)
target_include_directories(fluoro_renderer PUBLIC include PRIVATE src ${RANDOM123_INCLUDE_DIR})
target_link_libraries(fluoro_renderer
  PUBLIC glm::glm Threads::Threads
  PRIVATE PkgConfig::EPOXY PkgConfig::XRL PkgConfig::OIIO PNG::PNG ZLIB::ZLIB ${ITK_LIBRARIES})
# AVX2 code is compiled per function (target attributes) and chosen at run time; the ABI note
# GCC prints for such functions does not apply: nothing with AVX types crosses a plain call.
set_source_files_properties(src/cpu_slices_ray.cpp src/cpu_slices_tile.cpp PROPERTIES
  COMPILE_OPTIONS "-Wno-psabi")
# The noise's loops vectorise only if sqrt may be computed where its result is not used (both
# sides of a select): neither errno nor FP traps are read anywhere in Fluoro.
set_source_files_properties(src/noise.cpp PROPERTIES
  COMPILE_OPTIONS "-Wno-psabi;-fno-math-errno;-fno-trapping-math")
