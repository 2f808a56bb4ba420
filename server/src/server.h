// fluorod's state and its REST API, apart from the network (http_connection.cpp speaks Beast and
// hands requests here): the render service, the volume registry, the sessions and the metrics.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/thread_pool.hpp>

#include "auth.h"
#include "config.h"
#include "errors.h"
#include "metrics.h"
#include "records.h"
#include "render_service.h"
#include "session/session.h"
#include "volumes.h"

namespace fluoro::server {

// A file an upload was streamed into (in the registry's private folder); removed when the
// last reference goes, unless the registry has moved it on.
struct UploadFile {
  std::filesystem::path path;
  ~UploadFile();
};

struct Request {
  std::string method, path, query;  // path without the query string
  std::string content_type;
  std::string body;                    // JSON routes (at most kMaxJsonBody bytes)
  std::shared_ptr<UploadFile> upload;  // the upload route's body, on disk
  Principal who;                       // authenticated by the network side
};

inline constexpr std::size_t kMaxJsonBody = std::size_t{64} * 1024;
inline constexpr std::size_t kMaxSessionBody = protocol::kMaxDeviceControlBytes;  // with devices

// A held place under a limit (a connection, an upload, a one-shot render); released when the
// last copy goes.
using Slot = std::shared_ptr<void>;

struct Response {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;
  std::shared_ptr<void> hold = nullptr;  // kept until the answer is written (a download's slot)
};
using Reply = std::function<void(Response)>;  // may be called on any thread, exactly once

Response error_response(const ApiError& e);
struct Route;
class PacsSender;
// 405 for a method the route does not have: the message and the Allow header list its methods.
Response method_not_allowed(const std::string& method, const std::string& path, const Route& route);

class Server {
 public:
  Server(Config config,
         boost::asio::io_context& ioc);  // starts the render thread, loads the phantom
  ~Server();

  // Answers one REST request (everything but the WebSocket and MJPEG streams).
  void handle(const Request& req, const Reply& reply);

  std::shared_ptr<Session> session(const std::string& id) const;  // null when there is none
  // The session when `who` may see it (its owner or an operator); null otherwise, so another
  // trainee cannot tell a session exists.
  std::shared_ptr<Session> session_for(const std::string& id, const Principal& who) const;
  // Stops the session; its volume is released on the render thread, then done() is called.
  // False (and done never called) when there is no such session: it ended already.
  bool end_session(const std::string& id, const std::string& reason,
                   std::function<void()> done = {});
  void shutdown(const std::string& reason);  // ends every session

  const Config& config() const { return config_; }
  Metrics& metrics() { return metrics_; }
  void count_connection(int delta) { connections_ += delta; }

  // Access: the principal a token names (nullopt: refused); the server is open without tokens.
  std::optional<Principal> authenticate(const std::string& token) const {
    return tokens_.authenticate(token);
  }
  bool auth_required() const { return !tokens_.open(); }
  bool loopback_bind() const;

  // Limits. A TCP connection from `ip` (null: over --max-connections or its per-address cap);
  // an upload being received; both released when the Slot goes.
  // `proxy_check`: a --trusted-proxy's LOCAL connection (its health check), under no
  // per-address cap.
  Slot admit_connection(const std::string& ip, bool proxy_check = false);
  Slot upload_slot();
  // A new file for an upload's body, created O_EXCL|O_NOFOLLOW in the private upload folder.
  std::shared_ptr<UploadFile> new_upload_file(int& fd);

 private:
  void route(const Request& req, const Reply& reply);  // by the route table (routes.h)
  void create_session(const Request& req, const Reply& reply);
  // A spec on the volume as a new session starts it (fluorod's default fps, the volume's
  // anatomy, the cost check); POST /v1/render starts from the same. Throws as sim::merged.
  sim::SessionState initial_state(const protocol::SessionSpec& spec,
                                  const VolumeEntry& volume) const;
  sim::SessionLimits limits() const;
  void render_once(const Request& req, Reply reply);
  // GET /v1/sessions/{id}/runs/{run}: the run as a DICOM XA file.
  void download_run(const std::shared_ptr<Session>& s, const std::string& which,
                    const Reply& reply);
  void grow_vessels(const std::string& id, const std::string& body,
                    const Reply& reply);  // POST .../vessels
  void load_volume(const Request& req, const Reply& reply);
  void upload_volume(const Request& req, const Reply& reply);
  std::string health() const;
  // POST /v1/sessions?continues=ID: the record of a session lost with its node, taken over
  // (records.h take_over); null for a session afresh (no such live record of this owner, or no
  // database to ask). ApiError conflict when that session is live here.
  std::shared_ptr<const Continued> continued(const Request& req);
  // The live session `id` names (its id, or its record's: that of the session it continues),
  // when `who` may see it.
  std::shared_ptr<Session> session_for_record(const std::string& id, const Principal& who) const;
  // A session's record, live or kept after it ended, when `who` may see it (404 otherwise).
  std::string record_text(const std::string& id, const Principal& who) const;
  // GET /v1/records/{id}/rdsr: the record as a DICOM dose report, written on the DICOM thread.
  void download_rdsr(const std::string& id, const Principal& who, const Reply& reply);
  // One of the kMaxRunDownloads slots for writing (or reading) a DICOM file; ApiError busy.
  Slot dicom_slot();
  // GET /v1/records/{id}/runs/{run}: the live session's run, or the file --state-dir kept.
  void download_record_run(const std::string& id, const std::string& which, const Principal& who,
                           const Reply& reply);
  // The run store's file of run `number` of the runs named `name` (a record's id), sent as
  // `shown`'s; false when it has none. ApiError busy while it is being written.
  bool send_kept(const std::string& name, int number, const std::string& shown, const Reply& reply);
  // Run `number` of `record` from the PACS (--pacs; WADO-RS, on the DICOM thread), sent as
  // `shown`'s: a run whose file is on another node (a continued record's) or gone from this
  // one. false when there is no PACS or the record has no UIDs for the run.
  bool send_from_pacs(const nlohmann::json& record, int number, const std::string& shown,
                      const Reply& reply);
  // "; it was recorded on node N ..." when `record` says run `number` was recorded elsewhere.
  std::string recorded_elsewhere(const nlohmann::json& record, int number) const;

  Config config_;
  boost::asio::io_context& ioc_;
  Metrics metrics_;
  std::unique_ptr<RenderService> render_;
  std::shared_ptr<VolumeRegistry> volumes_;
  boost::asio::thread_pool encoders_;
  const std::chrono::steady_clock::time_point started_;

  TokenStore tokens_;         // read-only after construction
  mutable std::mutex mutex_;  // guards sessions_ (io threads: routes, sessions ending idle)
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  // The sessions' records: the ended ones, and the live ones' checkpoints (checkpoint()).
  RecordStore records_{config_.state_dir, config_.database, config_.node_id};
  // The Device Observer UID of this node's dose reports (the simulated X-ray system; new at
  // each start; an ended record keeps the one that made it).
  const std::string device_uid_ = dicom::new_uid();
  std::atomic<int> connections_{0};  // WebSocket and MJPEG subscribers (the gauge)

  // The counts under the caps; shared with the Slots, which may outlive the Server (a
  // connection's handler destroyed with the io_context).
  struct Counts {
    std::mutex mutex;
    int tcp = 0, uploads = 0;
    std::map<std::string, int> per_ip;
  };
  std::shared_ptr<Counts> counts_ = std::make_shared<Counts>();
  std::atomic<int> renders_{0};  // one-shot renders queued or running
  // Recorded runs and dose reports written as DICOM: on a thread of their own (never delaying
  // the sessions' frames on the encoders), at most two written or being sent at once.
  static constexpr int kMaxRunDownloads = 2;
  std::shared_ptr<std::atomic<int>> downloads_ = std::make_shared<std::atomic<int>>(0);
  boost::asio::thread_pool dicom_writer_{1};
  QualityMemory quality_memory_;  // render thread only (session/quality.h)
  std::shared_ptr<FrameDemand> demand_ = std::make_shared<FrameDemand>();
  // The sessions' recorded runs (recorder.h); shared: a session may outlive the server.
  std::shared_ptr<RecordingBudget> recording_;
  // --pacs: runs and dose reports to a PACS (pacs.h); shared with the run store's hook.
  std::shared_ptr<PacsSender> pacs_;
  // With --state-dir, the runs on disk under the same budget (session/run_store.h).
  std::shared_ptr<RunStore> run_store_;

  // With a database: each second, the live sessions' runs whose take ended go to the run store
  // (Session::settle_runs) and their records that changed to the database
  // (RecordStore::checkpoint), so that a node lost loses at most a second of records and no
  // finished run. A thread of its own (a database may be slow); stopped first when the server
  // goes.
  void checkpoint_loop();
  std::mutex checkpoint_mutex_;
  std::condition_variable checkpoint_wake_;
  bool checkpoint_stopping_ = false;  // under checkpoint_mutex_
  std::thread checkpointer_;
};

// Serves HTTP and WebSocket on bind:port (port 0: an ephemeral one) on the io_context's
// threads. Throws std::runtime_error when the address cannot be bound.
struct Listening {
  unsigned short port = 0;
  std::function<void()> stop;  // closes the listening socket (open connections stay)
};
Listening listen(Server& server, boost::asio::io_context& ioc, const std::string& bind,
                 unsigned short port);

}  // namespace fluoro::server
