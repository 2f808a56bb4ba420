# Demo clients of fluorod, built on the protocol library's client (web/ is served by fluorod).
add_executable(fluoro-trainer trainer/main.cpp)
# fluoro_sim for the bend rule its device paths must keep (sim/devices.h, check_bends);
# --as-needed keeps the renderer's libraries it never calls out of the binary.
target_link_libraries(fluoro-trainer PRIVATE fluoro_sim fluoro_protocol nlohmann_json::nlohmann_json Threads::Threads)
target_link_options(fluoro-trainer PRIVATE -Wl,--as-needed)
add_executable(fluoro-loadtest loadtest/main.cpp)
target_link_libraries(fluoro-loadtest PRIVATE fluoro_protocol nlohmann_json::nlohmann_json Threads::Threads)
# The protocol library opens libavcodec at run time (its H.264 decoder): it is not among the
# libraries the bundle bench/gpu.sh carries.
