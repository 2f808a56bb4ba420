add_library(fluoro_bench src/bench.cpp src/peer.cpp src/report.cpp)
target_include_directories(fluoro_bench PUBLIC include PRIVATE src)
target_link_libraries(fluoro_bench PUBLIC fluoro_renderer PRIVATE nlohmann_json::nlohmann_json)
