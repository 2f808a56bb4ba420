# Demo clients of fluorod, built on the protocol library's client (web/ is served by fluorod).
add_executable(fluoro-trainer trainer/main.cpp)
target_link_libraries(fluoro-trainer PRIVATE fluoro_protocol nlohmann_json::nlohmann_json Threads::Threads)
add_executable(fluoro-loadtest loadtest/main.cpp)
target_link_libraries(fluoro-loadtest PRIVATE fluoro_protocol nlohmann_json::nlohmann_json Threads::Threads)
