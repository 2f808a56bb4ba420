// fluorod's settings: defaults, then an optional JSON config file (--config), then flags.
#pragma once

#include <cstddef>
#include <string>

#include <glm/glm.hpp>

namespace fluoro::server {

struct Config {
  std::string bind = "127.0.0.1";
  int port = 8080;                     // 0: an ephemeral port (see port_file)
  std::string data_root;               // the only folder volumes load from
  std::size_t gpu_budget_bytes = std::size_t(2) << 30;
  int max_sessions = 32;
  double default_fps = 30;
  std::string log_level = "info";
  int io_threads = 2;
  int encode_threads = 2;
  std::size_t max_upload_bytes = std::size_t(1) << 30;
  double session_idle_s = 60;          // a session with no connection this long is ended
  glm::ivec3 phantom_dims{128, 128, 118};
  std::string port_file;               // written with the bound port once listening
  std::string web_root;                // static files served at / ("" = none)
  std::string node_id;                 // prefixes session ids, "n1-s3" (several nodes behind a proxy)
};

// Throws std::invalid_argument naming the flag or key; "--help" throws HelpRequested.
struct HelpRequested {};
Config parse_config(int argc, char** argv);
const char* usage();

}  // namespace fluoro::server
