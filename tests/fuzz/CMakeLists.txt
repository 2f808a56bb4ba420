# libFuzzer targets (Debian clang; the "fuzz" preset): scripts/fuzz.sh builds and runs them,
# for seconds in CI or for hours by hand. corpus/<target>/ holds their seeds; a crash found
# becomes a regression test (tests/server/ Hostile.*, tests/protocol/test_protocol.cpp).
set(FUZZ_FLAGS -fsanitize=fuzzer,address,undefined)
function(fuzz_target name)
  add_executable(${name} ${name}.cpp ${ARGN})
  target_link_options(${name} PRIVATE ${FUZZ_FLAGS})
endfunction()

# The protocol's message files compiled in (not the library: its Beast client is not fuzzed).
set(MESSAGES ${FLUORO_PROTOCOL_MESSAGES})
fuzz_target(fuzz_control ${MESSAGES})
fuzz_target(fuzz_session_spec ${MESSAGES})
fuzz_target(fuzz_frame_header ${MESSAGES})
fuzz_target(fuzz_device_points ${MESSAGES})
fuzz_target(fuzz_router ${MESSAGES} ${PROJECT_SOURCE_DIR}/server/src/routing.cpp
            ${PROJECT_SOURCE_DIR}/server/src/routes.cpp ${PROJECT_SOURCE_DIR}/server/src/auth.cpp)
target_include_directories(fuzz_router PRIVATE ${PROJECT_SOURCE_DIR}/server/src)
foreach(t fuzz_control fuzz_session_spec fuzz_frame_header fuzz_device_points fuzz_router)
  target_include_directories(${t} PRIVATE ${PROJECT_SOURCE_DIR}/protocol/include)
  target_link_libraries(${t} PRIVATE nlohmann_json::nlohmann_json)
endforeach()

# The readers alone: volume_io*.cpp and volume.cpp, without the GL renderer.
set(VOLUME_IO ${PROJECT_SOURCE_DIR}/renderer/src/volume_io.cpp ${PROJECT_SOURCE_DIR}/renderer/src/volume_io_checks.cpp
              ${PROJECT_SOURCE_DIR}/renderer/src/volume_io_dicom.cpp)
fuzz_target(fuzz_volume ${VOLUME_IO} ${PROJECT_SOURCE_DIR}/renderer/src/volume.cpp)
target_include_directories(fuzz_volume PRIVATE ${PROJECT_SOURCE_DIR}/renderer/include
                           ${PROJECT_SOURCE_DIR}/renderer/src)   # itk.h: ITK's headers under clang
target_link_libraries(fuzz_volume PRIVATE glm::glm ZLIB::ZLIB ${ITK_LIBRARIES})
