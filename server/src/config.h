// fluorod's settings: defaults, then an optional JSON config file (--config), then flags.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include <glm/glm.hpp>

namespace fluoro::server {

struct Config {
  std::string bind = "127.0.0.1";
  int port = 8080;        // 0: an ephemeral port (see port_file)
  std::string data_root;  // the only folder volumes load from
  std::string state_dir;  // what outlives the process (session records); empty: memory only
  std::string database;   // postgresql://... the records go to (records.h); empty: SQLite
  std::string pacs;  // a DICOMweb root the runs and dose reports go to (STOW-RS); needs state_dir
  double pacs_queue_mib = 1024;  // what may wait on disk for the PACS
  std::size_t gpu_budget_bytes = std::size_t(2) << 30;
  int max_sessions = 32;
  double default_fps = 30;
  std::string log_level = "info";
  std::string log_format = "text";  // or "json": one object per line (log.h)
  int io_threads = 2;
  int encode_threads = 2;
  std::size_t max_upload_bytes = std::size_t(1) << 30;
  double session_idle_s = 60;  // a session with no connection this long is ended
  glm::ivec3 phantom_dims{128, 128, 118};
  std::string port_file;  // written with the bound port once listening
  std::string web_root;   // static files served at / ("" = none)
  std::string node_id;    // prefixes session ids, "n1-s3..." (several nodes behind a proxy)

  // Who may do what (docs/SECURITY.md). Without a token file the server is open to anyone who
  // reaches it, so it then binds only to loopback unless insecure_open.
  std::string auth_token_file;
  bool insecure_open = false;
  std::vector<std::string>
      allowed_origins;  // "" entries never; empty list: the server's own origin
  std::vector<std::string>
      allowed_hosts;              // Host names; empty: loopback names when bound to loopback
  std::string tls_cert, tls_key;  // PEM files: HTTPS and WSS on the port (both or neither)
  // Proxies (HAProxy) whose PROXY v2 header names the client: caps and logs see that client,
  // and their LOCAL connections (health checks) count against no per-address cap. Addresses,
  // as inet_ntop writes them.
  std::vector<std::string> trusted_proxies;

  // Limits: no client starves the others.
  int max_connections = 512;  // open TCP connections in all
  int max_connections_per_ip = 64;
  int max_session_connections = 8;  // WebSocket + MJPEG per session
  int max_uploads = 2;              // uploads being received at once
  int max_renders = 4;              // one-shot renders (POST /v1/render) queued or running
  double max_recording_mib = 512;   // recorded runs' frames, all sessions together
  // Whose name recorded runs carry: an anonymous training patient, or (the operator allowing
  // it) the patient of a DICOM CT, from its tags once they pass dicom::patient_identity.
  bool runs_patient_identity = false;
  std::size_t max_voxels = std::size_t(512) * 512 * 1024;
  double max_job_samples = 4.3e9;    // rays x samples per GPU frame
  double max_cpu_job_samples = 3e8;  // rays x voxel crossings per CPU frame (siddon, slices-cpu)
  double max_controls_per_s = 1000;  // per WebSocket; the excess is dropped with one error
  double header_timeout_s = 15;      // a request's header (and a keep-alive wait) within this
};

// Throws std::invalid_argument naming the flag or key; "--help" throws HelpRequested.
struct HelpRequested {};
Config parse_config(int argc, char** argv);
const char* usage();

}  // namespace fluoro::server
