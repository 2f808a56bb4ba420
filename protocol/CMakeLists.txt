# Messages and validation (no network): control messages and events, the settings groups, devices
# and the binary messages; and the Beast client (client*.cpp only; https:// through OpenSSL) with
# its H.264 decoder (video.cpp: libavcodec's headers at build time, the library opened at run time).
# The sanitized twins (server/, tests/) compile FLUORO_PROTOCOL_MESSAGES themselves.
set(FLUORO_PROTOCOL_MESSAGES
  ${CMAKE_CURRENT_SOURCE_DIR}/src/messages.cpp ${CMAKE_CURRENT_SOURCE_DIR}/src/settings.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/src/devices.cpp ${CMAKE_CURRENT_SOURCE_DIR}/src/binary.cpp)
set(FLUORO_PROTOCOL_MESSAGES ${FLUORO_PROTOCOL_MESSAGES} PARENT_SCOPE)
add_library(fluoro_protocol ${FLUORO_PROTOCOL_MESSAGES}
            src/client.cpp src/client_http.cpp src/client_wire_log.cpp src/video.cpp)
target_include_directories(fluoro_protocol PUBLIC include)
target_link_libraries(fluoro_protocol PRIVATE nlohmann_json::nlohmann_json Boost::headers OpenSSL::SSL Threads::Threads
                      ${CMAKE_DL_LIBS})
target_include_directories(fluoro_protocol PRIVATE
                           $<TARGET_PROPERTY:PkgConfig::AVCODEC,INTERFACE_INCLUDE_DIRECTORIES>)
