add_executable(fluoro main.cpp options.cpp)
# fluoro_server for the session's device model (session/devices.h), so --devices renders what a
# session would.
target_link_libraries(fluoro PRIVATE fluoro_renderer fluoro_bench fluoro_protocol fluoro_server fluoro_dicom
                      nlohmann_json::nlohmann_json)
