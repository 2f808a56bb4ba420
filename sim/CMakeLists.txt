# fluoro_sim: what a frame is made of beyond the line integrals (docs/ARCHITECTURE.md): the
# state and its rules, devices as tubes, the tube's spectra, exposure and the ABC, the detector
# chain, physiology, vessel axes, the run header, the one frame function the session,
# POST /v1/render and `fluoro render` call, and its payloads (JPEG, PNG, raw, H.264 by libx264). Its own code makes no GL call and uses no Asio or
# Beast: it links the renderer (whose Renderer owns the GL) and the protocol (its messages).
# The sanitized daemons compile FLUORO_SIM_SOURCES themselves (server/CMakeLists.txt).
set(FLUORO_SIM_SOURCES
  src/state.cpp src/devices.cpp src/beams.cpp src/exposure.cpp src/physiology.cpp
  src/frame.cpp src/run_header.cpp src/vessels.cpp src/payload.cpp src/video.cpp)
list(TRANSFORM FLUORO_SIM_SOURCES PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/)
set(FLUORO_SIM_SOURCES ${FLUORO_SIM_SOURCES} PARENT_SCOPE)
add_library(fluoro_sim STATIC ${FLUORO_SIM_SOURCES})
target_include_directories(fluoro_sim PUBLIC include)
target_link_libraries(fluoro_sim PUBLIC fluoro_renderer fluoro_protocol fluoro_dicom
                      PRIVATE PkgConfig::TURBOJPEG PkgConfig::X264)
