# Messages and validation (no network), and the Beast client (client.cpp only; https:// through OpenSSL).
add_library(fluoro_protocol src/messages.cpp src/client.cpp)
target_include_directories(fluoro_protocol PUBLIC include)
target_link_libraries(fluoro_protocol PRIVATE nlohmann_json::nlohmann_json Boost::headers OpenSSL::SSL Threads::Threads)
