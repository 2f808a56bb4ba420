#include "config.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <stdexcept>

#include <arpa/inet.h>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/fields.h"

namespace fluoro::server {
namespace {

using nlohmann::json;
using protocol::parse_number;

double in_range(const std::string& key, double v, double lo, double hi) {
  if (v < lo || v > hi)
    throw std::invalid_argument(key + ": " + std::to_string(v) + " is outside [" +
                                std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return v;
}

glm::ivec3 to_dims(const std::string& key, const std::string& v) {
  glm::ivec3 d{0};
  std::size_t n = 0;
  if (std::sscanf(v.c_str(), "%dx%dx%d%zn", &d.x, &d.y, &d.z, &n) != 3 || n != v.size() ||
      d.x < 2 || d.y < 2 || d.z < 2 || d.x > 1024 || d.y > 1024 || d.z > 1024)
    throw std::invalid_argument(key + ": '" + v + "' must be NXxNYxNZ, each 2..1024");
  return d;
}

bool to_bool(const std::string& key, const std::string& v) {
  if (v == "true" || v == "1") return true;
  if (v == "false" || v == "0") return false;
  throw std::invalid_argument(key + ": '" + v + "' is not true or false");
}

// Comma-separated, and repeatable: each flag adds to the list.
void append_list(std::vector<std::string>& out, const std::string& v) {
  std::size_t i = 0;
  while (i <= v.size()) {
    std::size_t j = v.find(',', i);
    if (j == std::string::npos) j = v.size();
    if (j > i) out.push_back(v.substr(i, j - i));
    i = j + 1;
  }
}

std::vector<std::string> split_list(const std::string& v) {
  std::vector<std::string> out;
  append_list(out, v);
  return out;
}

// An IPv4 or IPv6 address, written as inet_ntop writes it (the form a socket's peer compares).
std::string ip_address(const std::string& key, const std::string& v) {
  unsigned char raw[sizeof(in6_addr)];
  char text[INET6_ADDRSTRLEN] = {};
  const int family = v.find(':') == std::string::npos ? AF_INET : AF_INET6;
  if (inet_pton(family, v.c_str(), raw) != 1 || !inet_ntop(family, raw, text, sizeof text))
    throw std::invalid_argument(key + ": '" + v +
                                "' is not an IP address (one proxy's; no names, no ranges)");
  return text;
}

// One setting by its key (flag name without "--", or the config file's key with '_' for '-').
void set(Config& c, const std::string& key, const std::string& v) {
  if (key == "bind")
    c.bind = v;
  else if (key == "port")
    c.port = int(in_range(key, parse_number(key, v), 0, 65535));
  else if (key == "data-root")
    c.data_root = v;
  else if (key == "state-dir")
    c.state_dir = v;
  else if (key == "database")
    c.database = v;
  else if (key == "pacs")
    c.pacs = v;
  else if (key == "pacs-queue-mib")
    c.pacs_queue_mib = in_range(key, parse_number(key, v), 1, 1 << 20);
  else if (key == "trusted-proxy")
    for (const std::string& a : split_list(v)) c.trusted_proxies.push_back(ip_address(key, a));
  else if (key == "gpu-budget-mb")
    c.gpu_budget_bytes = std::size_t(in_range(key, parse_number(key, v), 1, 1 << 24)) << 20;
  else if (key == "max-sessions")
    c.max_sessions = int(in_range(key, parse_number(key, v), 1, 10000));
  else if (key == "fps")
    c.default_fps = in_range(key, parse_number(key, v), 1, 60);
  else if (key == "log-level")
    c.log_level = v;
  else if (key == "log-format")
    c.log_format = v;
  else if (key == "io-threads")
    c.io_threads = int(in_range(key, parse_number(key, v), 1, 64));
  else if (key == "encode-threads")
    c.encode_threads = int(in_range(key, parse_number(key, v), 1, 64));
  else if (key == "max-upload-mb")
    c.max_upload_bytes = std::size_t(in_range(key, parse_number(key, v), 1, 1 << 16)) << 20;
  else if (key == "session-idle-s")
    c.session_idle_s = in_range(key, parse_number(key, v), 0.1, 86400);
  else if (key == "phantom-dims")
    c.phantom_dims = to_dims(key, v);
  else if (key == "port-file")
    c.port_file = v;
  else if (key == "web-root")
    c.web_root = v;
  else if (key == "node-id") {
    const bool ok = !v.empty() && v.size() <= 32 &&
                    std::all_of(v.begin(), v.end(),
                                [](unsigned char ch) { return std::isalnum(ch) || ch == '_'; });
    if (!ok)
      throw std::invalid_argument("node-id: '" + v + "' must be 1-32 letters, digits or '_'");
    c.node_id = v;
  } else if (key == "auth-token-file")
    c.auth_token_file = v;
  else if (key == "insecure-open")
    c.insecure_open = to_bool(key, v);
  else if (key == "allowed-origin")
    append_list(c.allowed_origins, v);
  else if (key == "allowed-host")
    append_list(c.allowed_hosts, v);
  else if (key == "tls-cert")
    c.tls_cert = v;
  else if (key == "tls-key")
    c.tls_key = v;
  else if (key == "max-connections")
    c.max_connections = int(in_range(key, parse_number(key, v), 1, 1000000));
  else if (key == "max-connections-per-ip")
    c.max_connections_per_ip = int(in_range(key, parse_number(key, v), 1, 1000000));
  else if (key == "max-session-connections")
    c.max_session_connections = int(in_range(key, parse_number(key, v), 1, 10000));
  else if (key == "max-uploads")
    c.max_uploads = int(in_range(key, parse_number(key, v), 1, 64));
  else if (key == "max-renders")
    c.max_renders = int(in_range(key, parse_number(key, v), 1, 1024));
  else if (key == "max-recording-mib")
    c.max_recording_mib = in_range(key, parse_number(key, v), 0, 4000);  // a run < 2^31 pixels
  else if (key == "runs-identity") {
    if (v != "anonymous" && v != "patient")
      throw std::invalid_argument("--runs-identity must be 'anonymous' or 'patient', not '" +
                                  v.substr(0, 20) + "'");
    c.runs_patient_identity = v == "patient";
  } else if (key == "max-voxels")
    c.max_voxels = std::size_t(in_range(key, parse_number(key, v), 8, 1e11));
  else if (key == "max-job-samples")
    c.max_job_samples = in_range(key, parse_number(key, v), 1e3, 1e13);
  else if (key == "max-cpu-job-samples")
    c.max_cpu_job_samples = in_range(key, parse_number(key, v), 1e3, 1e13);
  else if (key == "max-controls-per-s")
    c.max_controls_per_s = in_range(key, parse_number(key, v), 1, 1e6);
  else if (key == "header-timeout-s")
    c.header_timeout_s = in_range(key, parse_number(key, v), 0.1, 3600);
  else
    throw std::invalid_argument("unknown option --" + key);
}

void load_file(Config& c, const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::invalid_argument("config: cannot read " + path);
  json j;
  try {
    j = json::parse(in);
  } catch (const json::exception& e) {
    throw std::invalid_argument("config " + path + ": " + e.what());
  }
  if (!j.is_object()) throw std::invalid_argument("config " + path + ": must be a JSON object");
  for (auto it = j.begin(); it != j.end(); ++it) {
    std::string key = it.key();
    for (char& ch : key)
      if (ch == '_') ch = '-';
    const std::string v = it->is_string() ? it->get<std::string>() : it->dump();
    try {
      set(c, key, v);
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument("config " + path + ": " + e.what());
    }
  }
}

}  // namespace

const char* usage() {
  return "usage: fluorod [--config FILE.json] [--bind ADDR] [--port N] [--data-root DIR]\n"
         "               [--gpu-budget-mb N] [--max-sessions N] [--fps F] [--log-level "
         "error|warn|info|debug]\n"
         "               [--log-format text|json]\n"
         "               [--io-threads N] [--encode-threads N] [--max-upload-mb N] "
         "[--session-idle-s S]\n"
         "               [--runs-identity anonymous|patient] [--state-dir DIR]\n"
         "               [--database postgresql://...] [--pacs URL [--pacs-queue-mib N]]\n"
         "               [--phantom-dims NXxNYxNZ] [--port-file FILE] [--web-root DIR] [--node-id "
         "ID]\n"
         "  access:       [--auth-token-file FILE] [--insecure-open] [--allowed-origin URL,...]\n"
         "                [--allowed-host NAME,...] [--tls-cert CERT.pem --tls-key KEY.pem]\n"
         "                [--trusted-proxy ADDR,...]\n"
         "  limits:       [--max-connections N] [--max-connections-per-ip N] "
         "[--max-session-connections N]\n"
         "                [--max-uploads N] [--max-renders N] [--max-recording-mib N] "
         "[--max-voxels N]\n"
         "                [--max-job-samples N]"
         " [--max-cpu-job-samples N] [--max-controls-per-s N] [--header-timeout-s "
         "S]\n"
         "The config file holds the same settings as keys (data_root, gpu_budget_mb, ...); flags "
         "win.\n"
         "Defaults: 127.0.0.1:8080, data root $FLUORO_DATA_DIR or ../shared/data, 2048 MiB GPU "
         "budget,\n"
         "32 sessions, 30 fps, a session without a connection ends after 60 s.\n"
         "--node-id prefixes session ids (ID-s...), so a proxy in front of several nodes can route "
         "by id.\n"
         "Without --auth-token-file anyone who reaches the port may do anything: the server then "
         "binds\n"
         "only to loopback unless --insecure-open. The token file holds one bearer token per line\n"
         "(operators), or JSON {\"tokens\": [{\"name\": N, \"token\": T, \"role\": "
         "\"operator\"|\"trainee\"}]}.\n"
         "--runs-identity patient lets recorded runs carry a DICOM CT's patient name, ID, birth "
         "date\n"
         "and sex (default: an anonymous training patient).\n"
         "--state-dir keeps the ended sessions' records in DIR/records.sqlite3 and their runs in\n"
         "DIR/runs across restarts; --max-recording-mib is then the disk's (default: in memory,\n"
         "the newest 1000 records, the runs ending with their sessions).\n"
         "--database postgresql://USER:PASSWORD@HOST:PORT/DB keeps the records there instead, "
         "shared\n"
         "by the nodes behind one proxy: a live session's every second, so that a client's "
         "session\n"
         "recreated on another node continues its record (the runs stay under --state-dir).\n"
         "--pacs URL sends each run kept and each ended session's dose report to that DICOMweb\n"
         "root (STOW-RS), from a queue under --state-dir that survives restarts.\n"
         "--trusted-proxy ADDR takes the client's address from the PROXY v2 header that proxy "
         "sends\n"
         "(HAProxy send-proxy-v2): caps and logs see the client; its health checks (LOCAL) are\n"
         "under no per-address cap. Its connections without a header are its own.\n"
         "docs/SECURITY.md has every limit and its default.\n";
}

Config parse_config(int argc, char** argv) {
  Config c;
  if (const char* d = std::getenv("FLUORO_DATA_DIR"); d && *d)
    c.data_root = d;
  else
    c.data_root = "../shared/data";
  // The config file first, so that flags override it wherever they stand.
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == "--config") load_file(c, argv[i + 1]);
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if (a == "--help" || a == "-h") throw HelpRequested{};
    if (a.rfind("--", 0) != 0) throw std::invalid_argument("unexpected argument '" + a + "'");
    std::string key = a.substr(2), value;
    if (auto eq = key.find('='); eq != std::string::npos) {
      value = key.substr(eq + 1);
      key = key.substr(0, eq);
    } else if (key == "insecure-open") {
      value = "true";  // a switch: no value follows
    } else {
      if (i + 1 >= argc) throw std::invalid_argument("--" + key + " needs a value");
      value = argv[++i];
    }
    if (key == "config") continue;
    set(c, key, value);
  }
  return c;
}

}  // namespace fluoro::server
