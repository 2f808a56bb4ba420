# fluorod: Beast and Asio stay in http.cpp, session.cpp, api.cpp and main.cpp.
add_executable(fluorod
  src/main.cpp src/config.cpp src/auth.cpp src/routing.cpp src/log.cpp src/errors.cpp src/metrics.cpp src/render_service.cpp
  src/volumes.cpp src/encode.cpp src/session.cpp src/api.cpp src/http.cpp)
target_link_libraries(fluorod PRIVATE fluoro_renderer fluoro_protocol nlohmann_json::nlohmann_json
                      Boost::headers PkgConfig::TURBOJPEG OpenSSL::SSL Threads::Threads)
