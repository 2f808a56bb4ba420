// The REST API (docs/PROTOCOL.md): the server's life, its admission of connections, uploads and
// sessions, and the router, which the route table (routes.h) drives; every refusal an ApiError.
// The JSON bodies are api_bodies.cpp's; the routes that start work (a session, a one-shot
// render, a run's file, loads) are api_work.cpp's.
#include <algorithm>
#include <set>

#include <boost/asio/ip/address.hpp>
#include <boost/asio/post.hpp>

#include "api.h"
#include "fluoro/protocol/json_text.h"
#include "log.h"
#include "openapi.h"
#include "pacs.h"
#include "routes.h"
#include "routing.h"
#include "server.h"
#include "session/run_store.h"

namespace fluoro::server {
namespace asio = boost::asio;
using nlohmann::json;
using namespace api;

Response error_response(const ApiError& e) {
  return {http_status(e.code()), "application/json", error_body(e), {}};
}

Server::Server(Config config, asio::io_context& ioc)
    : config_(std::move(config)),
      ioc_(ioc),
      render_(std::make_unique<RenderService>()),
      volumes_(std::make_shared<VolumeRegistry>(*render_, metrics_, config_.data_root,
                                                config_.gpu_budget_bytes)),
      encoders_(std::size_t(config_.encode_threads)),
      started_(std::chrono::steady_clock::now()),
      recording_(
          std::make_shared<RecordingBudget>(std::int64_t(config_.max_recording_mib * 1024 * 1024))),
      pacs_(config_.pacs.empty()
                ? nullptr
                : std::make_shared<PacsSender>(config_.pacs, config_.state_dir,
                                               std::int64_t(config_.pacs_queue_mib * 1024 * 1024))),
      run_store_(
          config_.state_dir.empty()
              ? nullptr
              : std::make_shared<RunStore>(
                    config_.state_dir, recording_,
                    [pacs = pacs_](const std::string& session, int run, const std::string& path) {
                      if (pacs) pacs->send_file(session + "-run" + std::to_string(run), path);
                    })) {
  if (!config_.auth_token_file.empty()) tokens_ = TokenStore::from_file(config_.auth_token_file);
  if (tokens_.open() && !loopback_bind() && !config_.insecure_open)
    throw std::runtime_error(
        "no --auth-token-file: an open server binds to loopback only (bind " + config_.bind +
        " refused; give --auth-token-file FILE, or --insecure-open on a trusted network)");
  volumes_->set_limits(config_.max_voxels);
  FLUORO_LOG(info, (tokens_.open() ? std::string("access: open (no --auth-token-file)")
                                   : "access: " + std::to_string(tokens_.size()) + " token(s)"));
  FLUORO_LOG(info, "GL: " << render_->gl_renderer() << " (" << render_->egl_platform() << ")");
  volumes_->add_phantom(config_.phantom_dims);
  FLUORO_LOG(info, "built-in phantom loaded (" << config_.phantom_dims.x << "x"
                                               << config_.phantom_dims.y << "x"
                                               << config_.phantom_dims.z << ")");
  if (records_.persistent()) checkpointer_ = std::thread([this] { checkpoint_loop(); });
}

void Server::checkpoint_loop() {
  // Each session's last checkpoint, but its duration (which alone changes every second), and
  // when it was written.
  struct Written {
    std::string text;
    std::chrono::steady_clock::time_point at;
  };
  std::map<std::string, Written> last;
  std::set<std::string> elsewhere;  // taken over by another node: written there now
  std::unique_lock lock(checkpoint_mutex_);
  while (!checkpoint_wake_.wait_for(lock, std::chrono::seconds(1),
                                    [this] { return checkpoint_stopping_; })) {
    lock.unlock();
    std::vector<std::shared_ptr<Session>> live;
    {
      std::lock_guard l(mutex_);
      for (const auto& [id, s] : sessions_) live.push_back(s);
    }
    std::map<std::string, Written> now;
    std::set<std::string> still_elsewhere;
    const auto t = std::chrono::steady_clock::now();
    for (const auto& s : live) {
      try {
        s->settle_runs();  // first: the checkpoint lists the runs it kept
      } catch (const std::exception& e) {
        FLUORO_LOG(error, "session " << s->id() << ": runs not settled: " << e.what());
      }
      if (elsewhere.count(s->id())) {
        still_elsewhere.insert(s->id());
        continue;
      }
      try {
        json record = s->record();
        record["node"] = config_.node_id;
        record["dicom"]["device_observer_uid"] = device_uid_;
        json same = record;
        same.erase("duration_s");
        std::string text = protocol::dump(same);
        // A record of thousands of events (megabytes) goes at most at 1 MiB/s of its size: a
        // second for 1 MiB, four for 4 MiB; most are a few KiB, written each second. One that
        // did not change is written again each kHeartbeat, so that other nodes can tell a
        // node that is gone (RecordStore::kLostAfter).
        const auto it = last.find(s->id());
        if (it != last.end() &&
            ((it->second.text == text && t - it->second.at < RecordStore::kHeartbeat) ||
             t - it->second.at < std::chrono::duration<double>(double(text.size()) / (1 << 20)))) {
          now[s->id()] = it->second;
          continue;
        }
        switch (records_.checkpoint(record, [&] { return s->live(); })) {
          case RecordStore::Checkpoint::written:
            now[s->id()] = {std::move(text), t};
            break;
          case RecordStore::Checkpoint::taken_over:
            FLUORO_LOG(warn, "session " << s->id()
                                        << ": its record was continued on another node (its "
                                           "client recreated it there); not checkpointed here");
            still_elsewhere.insert(s->id());
            break;
          case RecordStore::Checkpoint::failed:  // tried again next second
          case RecordStore::Checkpoint::ended:
            break;
        }
      } catch (const std::exception& e) {  // never ends the thread
        FLUORO_LOG(error, "session " << s->id() << ": not checkpointed: " << e.what());
      }
    }
    last = std::move(now);
    elsewhere = std::move(still_elsewhere);
    lock.lock();
  }
}

// The io threads have stopped by now (main.cpp). Sessions end first, then the render thread
// stops (its queued jobs are dropped) and frees the GPU, then the encoders finish.
Server::~Server() {
  if (checkpointer_.joinable()) {
    {
      std::lock_guard lock(checkpoint_mutex_);
      checkpoint_stopping_ = true;
    }
    checkpoint_wake_.notify_all();
    checkpointer_.join();
  }
  const auto t0 = std::chrono::steady_clock::now();
  auto ms = [&] {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  };
  shutdown("server shutting down");
  volumes_->stop();
  FLUORO_LOG(info, "shutdown: volumes stopped at " << ms() << " ms");
  render_.reset();
  FLUORO_LOG(info, "shutdown: render thread stopped at " << ms() << " ms");
  encoders_.join();
  FLUORO_LOG(info, "shutdown: encoders done at " << ms() << " ms");
  dicom_writer_.join();
}

std::shared_ptr<Session> Server::session(const std::string& id) const {
  std::lock_guard lock(mutex_);
  auto it = sessions_.find(id);
  return it == sessions_.end() ? nullptr : it->second;
}

std::shared_ptr<Session> Server::session_for(const std::string& id, const Principal& who) const {
  auto s = session(id);
  return s && who.may_see(s->owner()) ? s : nullptr;
}

std::shared_ptr<Session> Server::session_for_record(const std::string& id,
                                                    const Principal& who) const {
  std::lock_guard lock(mutex_);
  if (auto it = sessions_.find(id); it != sessions_.end())  // a session's id
    return who.may_see(it->second->owner()) ? it->second : nullptr;
  for (const auto& [sid, s] : sessions_)  // a session that continues another's record
    if (s->record_id() == id) return who.may_see(s->owner()) ? s : nullptr;
  return nullptr;
}

std::string Server::record_text(const std::string& id, const Principal& who) const {
  // A run is stored (here) while the run store has its file: the budget may have taken some
  // since, and without --state-dir none outlives its session. `carried`: only the runs an
  // earlier part of a continued record made (the live recorder knows its own).
  const auto stored_here = [&](json& record, bool carried) {
    const std::string name = record.at("id");  // the runs' name in the store
    for (json& run : record.at("runs")) {
      if (carried && !run.contains("recorded_on")) continue;
      const int number = run.at("run").get<int>();
      const bool kept = run_store_ && run_store_->has(name, number) != RunStore::Has::none;
      run["stored"] = kept;
      run["dicom"] =
          kept ? json("/v1/records/" + name + "/runs/" + std::to_string(number)) : json(nullptr);
    }
  };
  if (const auto s = session_for_record(id, who)) {
    json record = s->record();
    record["node"] = config_.node_id;
    record["dicom"]["device_observer_uid"] = device_uid_;
    stored_here(record, true);
    return protocol::dump(record);
  }
  if (auto e = records_.find(id); e && who.may_see(e->owner)) {
    json record = json::parse(e->text);
    stored_here(record, false);
    return protocol::dump(record);
  }
  throw ApiError(ErrorCode::not_found, "id", "no record '" + protocol::printable(id) + "'");
}

bool Server::loopback_bind() const {
  boost::system::error_code ec;
  const auto a = asio::ip::make_address(config_.bind, ec);
  return !ec && a.is_loopback();
}

UploadFile::~UploadFile() {
  std::error_code ec;
  if (!path.empty()) std::filesystem::remove(path, ec);
}

Slot Server::admit_connection(const std::string& ip, bool proxy_check) {
  auto c = counts_;
  std::lock_guard lock(c->mutex);
  if (proxy_check) {  // a trusted proxy's health check: under the total only
    if (c->tcp >= config_.max_connections) return nullptr;
    ++c->tcp;
    return Slot(static_cast<void*>(c.get()), [c](void*) {
      std::lock_guard l(c->mutex);
      --c->tcp;
    });
  }
  if (c->tcp >= config_.max_connections || c->per_ip[ip] >= config_.max_connections_per_ip) {
    if (c->per_ip[ip] == 0) c->per_ip.erase(ip);
    return nullptr;
  }
  ++c->tcp;
  ++c->per_ip[ip];
  return Slot(static_cast<void*>(c.get()), [c, ip](void*) {
    std::lock_guard l(c->mutex);
    --c->tcp;
    if (--c->per_ip[ip] <= 0) c->per_ip.erase(ip);
  });
}

Slot Server::upload_slot() {
  auto c = counts_;
  std::lock_guard lock(c->mutex);
  if (c->uploads >= config_.max_uploads) return nullptr;
  ++c->uploads;
  return Slot(static_cast<void*>(c.get()), [c](void*) {
    std::lock_guard l(c->mutex);
    --c->uploads;
  });
}

std::shared_ptr<UploadFile> Server::new_upload_file(int& fd) {
  return volumes_->new_upload_file(fd);
}

bool Server::end_session(const std::string& id, const std::string& reason,
                         std::function<void()> done) {
  std::shared_ptr<Session> s;
  {
    std::lock_guard lock(mutex_);
    auto it = sessions_.find(id);
    if (it == sessions_.end()) return false;
    s = it->second;
    sessions_.erase(it);
  }
  if (run_store_) run_store_->ending(s->record_id());  // its runs are written once it is gone
  s->stop(reason);
  try {
    json record = s->record();
    record["node"] = config_.node_id;
    record["dicom"]["device_observer_uid"] = device_uid_;
    records_.keep(record);
    if (pacs_)  // its dose report, written on the sender's thread
      pacs_->send(s->record_id() + "-rdsr", [record] {
        dicom::DoseReport d = dose_report(record);
        d.software_version = std::string("fluorod ") + build_version();
        return dicom::write_rdsr(d);
      });
  } catch (const std::exception& e) {  // never stops the ending: the session is gone already
    FLUORO_LOG(warn, "session " << id << ": its record was not kept: " << e.what());
  }
  render_->submit_frame([s, done = std::move(done)](Renderer& r) {
    s->release_volume(r);
    if (done) done();
  });
  metrics_.sessions_ended++;
  FLUORO_EVENT(info, "session_ended", session_fields(id), "session ended: " << reason);
  return true;
}

void Server::shutdown(const std::string& reason) {
  std::vector<std::string> ids;
  {
    std::lock_guard lock(mutex_);
    for (const auto& [id, s] : sessions_) ids.push_back(id);
  }
  for (const auto& id : ids) end_session(id, reason);
}

std::string Server::health() const {
  int sessions;
  {
    std::lock_guard lock(mutex_);
    sessions = int(sessions_.size());
  }
  return protocol::dump(
      json{{"status", "ok"},
           {"node", config_.node_id},
           {"gl_renderer", render_->gl_renderer()},
           {"egl", render_->egl_platform()},
           {"sessions", sessions},
           {"max_sessions", config_.max_sessions},
           {"volumes", volumes_->list().size()},
           {"gpu_bytes", volumes_->gpu_bytes()},
           {"uptime_s",
            std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count()}});
}

void Server::handle(const Request& req, const Reply& reply) {
  metrics_.http_requests++;
  Reply counted = [this, reply](Response r) {
    if (r.status >= 400) metrics_.http_errors++;
    reply(std::move(r));
  };
  try {
    route(req, counted);
  } catch (...) {  // every refusal, and a last guard: a bug answers 500, the server serves on
    counted(error_response(api_error(std::current_exception(), req.method + " " + req.path)));
  }
}

namespace {
void require_operator(const Principal& who, std::string_view work) {
  if (who.role != Role::operator_)
    throw ApiError(ErrorCode::forbidden, "",
                   "the trainee role may not " + std::string(work) + " (an operator token may)");
}
}  // namespace

Response method_not_allowed(const std::string& method, const std::string& path,
                            const Route& route) {
  const std::string allowed = allowed_methods(route);
  Response r = error_response(ApiError(
      ErrorCode::method_not_allowed, "",
      protocol::printable(method) + " " + protocol::printable(path) + ": allowed: " + allowed));
  r.headers.emplace_back("Allow", allowed);  // RFC 9110 15.5.6: a 405 lists the route's methods
  return r;
}

sim::SessionLimits Server::limits() const {
  return {config_.max_job_samples, config_.max_cpu_job_samples, config_.max_session_connections};
}

// The route table (routes.h) decides the route, whether it has the method (405) and whether
// the caller's role may use it (403); the handler it names is a case here.
void Server::route(const Request& req, const Reply& counted) {
  const RouteMatch match = match_route(req.path);
  if (!match.route)
    throw ApiError(ErrorCode::not_found, "",
                   "no route " + protocol::printable(req.path) +
                       (api_path(req.path) ? "" : " (the API is under /v1)"));
  const MethodRule* rule = match.route->rule(req.method);
  if (!rule) return counted(method_not_allowed(req.method, req.path, *match.route));
  if (rule->access == Access::operator_) require_operator(req.who, rule->work);
  const std::string& m = req.method;
  const std::vector<std::string>& p = match.params;
  switch (match.route->handler) {
    case Handler::health:
      return counted({200, "application/json", health(), {}});
    case Handler::metrics: {
      Gauges g;
      {
        std::lock_guard lock(mutex_);
        g.sessions = int(sessions_.size());
      }
      g.connections = connections_;
      g.volumes = int(volumes_->list().size());
      g.gpu_bytes = volumes_->gpu_bytes();
      g.gpu_budget_bytes = volumes_->budget();
      g.queue_depth = render_->queue_depth();
      g.record_write_errors = records_.write_errors();
      g.run_write_errors = run_store_ ? run_store_->write_errors() : 0;
      if (pacs_) {
        const PacsSender::Counts c = pacs_->counts();
        g.pacs_sent = c.sent;
        g.pacs_failures = c.failures;
        g.pacs_dropped = c.dropped;
        g.pacs_queue_bytes = c.queued_bytes;
      }
      return counted({200, "text/plain; version=0.0.4", prometheus_text(metrics_, g), {}});
    }
    case Handler::index:
      return counted(json_response(200, {{"service", "fluorod"},
                                         {"protocol_version", protocol::kVersion},
                                         {"volumes", "/v1/volumes"},
                                         {"sessions", "/v1/sessions"},
                                         {"records", "/v1/records"},
                                         {"render", "/v1/render"},
                                         {"openapi", "/v1/openapi.json"}}));
    case Handler::openapi:
      return counted({200, "application/json", openapi_json(), {}});
    case Handler::files:
      // On the encoder pool: a walk of the data root's folders is file-system I/O.
      asio::post(encoders_, [this, counted] {
        try {
          const VolumeRegistry::RootListing l = volumes_->root_files();
          json files = json::array();
          for (const auto& f : l.files)
            files.push_back(
                {{"path", f.path}, {"kind", f.kind}, {"bytes", f.bytes}, {"files", f.files}});
          counted(json_response(200, {{"files", files}, {"truncated", l.truncated}}));
        } catch (...) {
          counted(error_response(api_error(std::current_exception(), "files")));
        }
      });
      return;
    case Handler::volumes:
      if (m == "GET") {
        json list = json::array();
        for (const auto& e : volumes_->list())
          list.push_back(describe(e, config_.runs_patient_identity));
        return counted(json_response(200, {{"volumes", list}}));
      }
      return load_volume(req, counted);
    case Handler::upload:
      return upload_volume(req, counted);
    case Handler::vessels:
      if (m == "GET") return counted(json_response(200, vessels_of(volumes_->find(p[0]), p[0])));
      return grow_vessels(p[0], req.body, counted);
    case Handler::volume:
      if (m == "GET") {
        auto e = volumes_->find(p[0]);
        if (!e)
          throw ApiError(ErrorCode::not_found, "id",
                         "no volume '" + protocol::printable(p[0]) + "'");
        return counted(json_response(200, describe(*e, config_.runs_patient_identity)));
      }
      volumes_->remove(p[0]);
      return counted({204, "application/json", "", {}});
    case Handler::sessions: {
      if (m == "POST") return create_session(req, counted);
      std::vector<std::shared_ptr<Session>> all;
      {
        std::lock_guard lock(mutex_);
        for (const auto& [id, s] : sessions_)
          if (req.who.may_see(s->owner())) all.push_back(s);
      }
      json list = json::array();
      for (const auto& s : all) list.push_back(json::parse(s->describe()));
      return counted(json_response(200, {{"sessions", list}}));
    }
    case Handler::session: {
      auto s = session_for(p[0], req.who);
      if (!s)
        throw ApiError(ErrorCode::not_found, "id",
                       "no session '" + protocol::printable(p[0]) + "'");
      if (m == "DELETE") {  // answered once the volume is released: it can be deleted next
        // A second DELETE racing this one finds the session gone: 404, never silence.
        if (!end_session(p[0], "deleted", [counted] {
              counted({204, "application/json", "", {}});
            }))
          throw ApiError(ErrorCode::not_found, "id",
                         "no session '" + protocol::printable(p[0]) + "' (it ended)");
        return;
      }
      if (m == "PATCH") s->update(spec_from(req.body));
      return counted({200, "application/json", s->describe(), {}});
    }
    case Handler::runs: {
      auto s = session_for(p[0], req.who);
      if (!s)
        throw ApiError(ErrorCode::not_found, "id",
                       "no session '" + protocol::printable(p[0]) + "'");
      if (p.size() == 1) return counted(json_response(200, runs_of(*s, *recording_)));
      return download_run(s, p[1], counted);
    }
    case Handler::record:
      return counted({200, "application/json", record_text(p[0], req.who), {}});
    case Handler::rdsr:
      return download_rdsr(p[0], req.who, counted);
    case Handler::record_run:
      return download_record_run(p[0], p[1], req.who, counted);
    case Handler::records: {
      // The stored records (ended ones, and other nodes' live checkpoints), then this node's
      // live sessions' (a session ended meanwhile is in both: its ended line wins).
      std::vector<std::shared_ptr<Session>> live;
      {
        std::lock_guard lock(mutex_);
        for (const auto& [id, s] : sessions_)
          if (req.who.may_see(s->owner())) live.push_back(s);
      }
      std::map<std::string, json> lines;
      for (const auto& s : live) lines[s->record_id()] = record_summary(s->record());
      json list = json::array();
      // An operator sees every record, a trainee hers (the store filters: its list is bounded).
      const bool all = req.who.role == Role::operator_;
      for (const RecordStore::Entry& e :
           records_.all(all ? std::nullopt : std::optional<std::string>(req.who.name))) {
        // A session live here has its checkpoint there too, a second older than its line.
        const auto here = lines.find(e.id);
        if (here != lines.end() &&
            (e.summary.value("live", false) || e.summary.value("lost", false)))
          continue;
        if (here != lines.end()) lines.erase(here);
        list.push_back(e.summary);
      }
      for (auto& [id, line] : lines) list.push_back(std::move(line));
      return counted(json_response(200, {{"records", list}}));
    }
    case Handler::render:
      return render_once(req, counted);
    case Handler::stream:  // the network side upgrades these before a request is made of them
      throw ApiError(ErrorCode::bad_request, "",
                     protocol::printable(req.path) +
                         " is a stream: a GET on a connection of its own (a WebSocket upgrade, "
                         "or the MJPEG answer)");
  }
}

}  // namespace fluoro::server
