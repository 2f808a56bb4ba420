add_executable(fluoro main.cpp options.cpp)
target_link_libraries(fluoro PRIVATE fluoro_renderer fluoro_bench fluoro_protocol nlohmann_json::nlohmann_json)
