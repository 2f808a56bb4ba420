// The REST API (docs/PROTOCOL.md): routes, JSON bodies, and every refusal as an ApiError.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>

#include <boost/asio/ip/address.hpp>
#include <boost/asio/post.hpp>
#include "fluoro/protocol/fields.h"
#include "fluoro/protocol/json_text.h"

#include "encode.h"
#include "fluoro/dicom/run.h"
#include "fluoro/sim/frame.h"
#include "log.h"
#include "openapi.h"
#include "routes.h"
#include "routing.h"
#include "server.h"

namespace fluoro::server {
namespace asio = boost::asio;
using nlohmann::json;

namespace {

Response json_response(int status, const json& j) {
  return {status, "application/json", protocol::dump(j), {}};
}

// runs_identity: whose name its recorded runs carry (fluorod --runs-identity; the reason when
// the operator allowed the patient's but its tags did not pass).
json describe(const VolumeEntry& e, bool patient_identity) {
  json j = {{"id", e.id},          {"name", e.name},
            {"source", e.source},  {"state", e.ready ? "ready" : "loading"},
            {"sessions", e.users}, {"gpu_bytes", e.gpu_bytes},
            {"labels", e.labels}};
  if (e.volume) {
    const auto& g = e.volume->grid;
    j["dims"] = {g.dims.x, g.dims.y, g.dims.z};
    j["spacing_mm"] = {g.spacing.x, g.spacing.y, g.spacing.z};
    j["origin_mm"] = {g.origin.x, g.origin.y, g.origin.z};
    j["hu_range"] = {e.hu_range[0], e.hu_range[1]};
    std::string refused;
    const bool patient =
        sim::run_identity(e.volume->patient, patient_identity, &refused).has_value();
    j["runs_identity"] = patient ? "patient" : "anonymous";
    if (!refused.empty()) j["runs_identity_refused"] = refused;
  }
  return j;
}

// GET /v1/volumes/{id}/vessels: the axes computed when the volume's labels were set.
json vessels_of(const std::optional<VolumeEntry>& e, const std::string& id) {
  const std::string shown = protocol::printable(id);
  if (!e) throw ApiError(ErrorCode::not_found, "id", "no volume '" + shown + "'");
  if (!e->ready)
    throw ApiError(ErrorCode::conflict, "id", "volume '" + shown + "' is still loading");
  if (!e->axes)
    throw ApiError(ErrorCode::not_found, "id",
                   "volume '" + shown +
                       "' has no vessel labels: load it with \"labels\" (a label volume on its "
                       "grid) or grow them (POST /v1/volumes/" +
                       shown + "/vessels)");
  json list = json::array();
  for (const sim::VesselAxis& a : *e->axes) {
    const auto name = e->label_names.find(a.label);
    const bool named = name != e->label_names.end();
    const double flow = named ? resting_blood_flow_ml_s(name->second) : 0.0;
    list.push_back(
        {{"label", a.label},
         {"name", named ? json(name->second) : json(nullptr)},
         // Resting flow the contrast mixes into (docs/PHYSICS.md); null where not known.
         {"blood_flow_ml_s", flow > 0 ? json(flow) : json(nullptr)},
         {"voxels", a.voxels},
         {"radius_mm", a.radius_mm},
         {"centreline",
          {{a.ends[0].x, a.ends[0].y, a.ends[0].z}, {a.ends[1].x, a.ends[1].y, a.ends[1].z}}}});
  }
  return {{"vessels", list}};
}

protocol::SessionSpec spec_from(const std::string& body) {
  // Only devices let a spec past the 64 KiB of every other JSON body (the network side let it
  // through for them): anything else that large (no devices, an empty list, not JSON) is too
  // large (413, as for any JSON route), not merely bad.
  if (body.size() > kMaxJsonBody) {
    const json j = json::parse(body, nullptr, false);
    const auto d = j.is_object() ? j.find("devices") : j.end();
    if (!j.is_object() || d == j.end() || !d->is_array() || d->empty())
      throw ApiError(ErrorCode::payload_too_large, "body",
                     "the body exceeds the " + std::to_string(kMaxJsonBody >> 10) +
                         " KiB limit of a session spec without devices");
  }
  try {
    return protocol::parse_session_spec(body.empty() ? "{}" : body);
  } catch (const protocol::ProtocolError&) {
    throw api_error(std::current_exception(), "");
  }
}

// The protocol's field readers (fields.h), their refusals as ApiErrors with the same texts.
template <class F>
auto read_fields(F&& f) {
  try {
    return f();
  } catch (const protocol::ProtocolError& e) {
    throw ApiError(ErrorCode::bad_request, e.field(), e.reason());
  }
}

// Answers a registry result: the entry (201 new, 200 already loaded) or the refusal.
VolumeRegistry::Done reply_loaded(const Reply& reply, bool patient_identity) {
  return [reply, patient_identity](VolumeRegistry::Result r) {
    if (auto* e = std::get_if<ApiError>(&r)) return reply(error_response(*e));
    const auto& l = std::get<VolumeRegistry::Loaded>(r);
    reply(json_response(l.existing ? 200 : 201, describe(l.entry, patient_identity)));
  };
}

// A session's runs (GET /v1/sessions/{id}/runs), and the budget they share with the others.
json runs_of(const Session& s, const RecordingBudget& budget) {
  json list = json::array();
  for (const Recorder::Summary& r : s.runs().list())
    list.push_back({{"run", r.run},
                    {"started", r.started},
                    {"frames", r.frames},
                    {"duration_s", r.duration_s},
                    {"subtraction", protocol::to_string(r.subtraction)},
                    {"masks", r.masks},
                    {"cols", r.cols},
                    {"rows", r.rows},
                    {"air_kerma_mgy", r.air_kerma_mgy},
                    {"dap_gy_cm2", r.dap_gy_cm2},
                    {"bytes", r.bytes},
                    {"recording", s.recording_into(r)},
                    {"truncated", r.truncated},
                    {"dicom", "/v1/sessions/" + s.id() + "/runs/" + std::to_string(r.run)}});
  return {{"runs", list},
          {"recording_budget_bytes", budget.cap},
          {"recording_used_bytes", budget.used.load()}};
}

}  // namespace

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
      recording_(std::make_shared<RecordingBudget>(
          std::int64_t(config_.max_recording_mib * 1024 * 1024))) {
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
}

// The io threads have stopped by now (main.cpp). Sessions end first, then the render thread
// stops (its queued jobs are dropped) and frees the GPU, then the encoders finish.
Server::~Server() {
  shutdown("server shutting down");
  volumes_->stop();
  render_.reset();
  encoders_.join();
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

bool Server::loopback_bind() const {
  boost::system::error_code ec;
  const auto a = asio::ip::make_address(config_.bind, ec);
  return !ec && a.is_loopback();
}

UploadFile::~UploadFile() {
  std::error_code ec;
  if (!path.empty()) std::filesystem::remove(path, ec);
}

Slot Server::admit_connection(const std::string& ip) {
  auto c = counts_;
  std::lock_guard lock(c->mutex);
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
  s->stop(reason);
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
      return counted({200, "text/plain; version=0.0.4", prometheus_text(metrics_, g), {}});
    }
    case Handler::index:
      return counted(json_response(200, {{"service", "fluorod"},
                                         {"protocol_version", protocol::kVersion},
                                         {"volumes", "/v1/volumes"},
                                         {"sessions", "/v1/sessions"},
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
    case Handler::render:
      return render_once(req, counted);
    case Handler::stream:  // the network side upgrades these before a request is made of them
      throw ApiError(ErrorCode::bad_request, "",
                     protocol::printable(req.path) +
                         " is a stream: a GET on a connection of its own (a WebSocket upgrade, "
                         "or the MJPEG answer)");
  }
}

sim::SessionState Server::initial_state(const protocol::SessionSpec& spec,
                                        const VolumeEntry& volume) const {
  sim::SessionState s;
  s.fps = config_.default_fps;
  sim::with_anatomy(s, volume);
  s = sim::merged(s, spec);
  sim::check_cost(s, volume.volume->grid.dims, limits());
  return s;
}

void Server::create_session(const Request& req, const Reply& reply) {
  const protocol::SessionSpec spec = spec_from(req.body);
  auto lease = volumes_->acquire(spec.volume.value_or("phantom"));
  const sim::SessionState initial = initial_state(spec, lease->entry());
  std::shared_ptr<Session> s;
  {
    std::lock_guard lock(mutex_);
    if (int(sessions_.size()) >= config_.max_sessions)
      throw ApiError(
          ErrorCode::too_many_sessions, "",
          "the server is at its limit of " + std::to_string(config_.max_sessions) + " sessions");
    const std::string id = (config_.node_id.empty() ? "" : config_.node_id + "-") + "s" +
                           random_hex128();  // unguessable
    SessionDeps deps{
        ioc_,
        *render_,
        encoders_,
        metrics_,
        config_.session_idle_s,
        [this](const std::string& sid) { end_session(sid, "no connection for a while (idle)"); },
        &quality_memory_,
        demand_,
        limits(),
        recording_,
        config_.runs_patient_identity};
    s = std::make_shared<Session>(id, deps, std::move(lease), initial, req.who.name);
    sessions_[id] = s;
  }
  metrics_.sessions_created++;
  s->start();
  FLUORO_EVENT(info, "session_created", session_fields(s->id()),
               "session created on volume "
                   << s->volume_id() << (req.who.name.empty() ? "" : " for " + req.who.name));
  reply({201, "application/json", s->describe(), {{"Location", "/v1/sessions/" + s->id()}}});
}

// The DICOM file is written on the encoder pool: a long run is hundreds of MB to copy.
void Server::download_run(const std::shared_ptr<Session>& s, const std::string& which,
                          const Reply& reply) {
  int number = 0;
  const bool digits =
      !which.empty() && which.size() <= 6 &&
      std::all_of(which.begin(), which.end(), [](char c) { return c >= '0' && c <= '9'; });
  if (digits) number = std::stoi(which);
  std::optional<dicom::Run> run;
  if (number > 0) run = s->runs().run(number);
  if (!run)
    throw ApiError(ErrorCode::not_found, "run",
                   "session " + s->id() + " has no run '" + protocol::printable(which) +
                       "' with frames (GET /v1/sessions/" + s->id() + "/runs lists them)");
  run->software_version = std::string("fluorod ") + build_version();
  // A file being written holds about twice its run: two at a time, counted until sent.
  if (downloads_->fetch_add(1) >= kMaxRunDownloads) {
    (*downloads_)--;
    throw ApiError(ErrorCode::busy, "",
                   "two recorded runs are being written already; try again shortly");
  }
  std::shared_ptr<void> slot(nullptr, [n = downloads_](void*) { (*n)--; });
  asio::post(dicom_writer_, [run = std::move(*run), id = s->id(), number, reply, slot]() mutable {
    try {
      Response r{200,
                 "application/dicom",
                 dicom::write_run(run),
                 {{"Content-Disposition", "attachment; filename=\"fluoro-" + id + "-run" +
                                              std::to_string(number) + ".dcm\""}},
                 std::move(slot)};
      run = {};  // the frames are in the file now
      reply(std::move(r));
    } catch (...) {
      reply(error_response(api_error(std::current_exception(), "run")));
    }
  });
}

void Server::load_volume(const Request& req, const Reply& reply) {
  struct Load {
    std::string path, series, name, labels;
  };
  const Load l = read_fields([&] {
    const json j = protocol::parse_json_object(req.body, "the body");
    protocol::only_fields(j, {"path", "series", "name", "labels"});
    return Load{protocol::required(protocol::read_string(j, "path"), "path"),
                protocol::read_string(j, "series").value_or(""),
                protocol::read_string(j, "name").value_or(""),
                protocol::read_string(j, "labels").value_or("")};
  });
  volumes_->load(l.path, l.series, l.name, l.labels,
                 reply_loaded(reply, config_.runs_patient_identity));
}

void Server::upload_volume(const Request& req, const Reply& reply) {
  const auto q = parse_query(req.query);
  auto f = q.find("filename");
  if (f == q.end() || f->second.empty())
    throw ApiError(ErrorCode::bad_request, "filename",
                   "missing: ?filename=NAME.nii.gz (the format comes from it)");
  std::error_code ec;
  if (!req.upload || std::filesystem::file_size(req.upload->path, ec) == 0 || ec)
    throw ApiError(ErrorCode::bad_request, "body", "the upload is empty");
  auto n = q.find("name");
  volumes_->load_upload(req.upload, f->second, n == q.end() ? "" : n->second,
                        reply_loaded(reply, config_.runs_patient_identity));
}

// POST /v1/volumes/{id}/vessels: {"seed_mm": [x, y, z], "hu_min": lo, "hu_max": hi}. The flood
// fill runs on the encoder pool, not on an io thread.
void Server::grow_vessels(const std::string& id, const std::string& body, const Reply& reply) {
  struct Grow {
    glm::dvec3 seed;
    double lo, hi;
  };
  const Grow g = read_fields([&] {
    const json j = protocol::parse_json_object(body, "the body");
    protocol::only_fields(j, {"seed_mm", "hu_min", "hu_max"});
    for (const char* k : {"seed_mm", "hu_min", "hu_max"})  // every one present, before its value
      if (!j.contains(k)) throw protocol::ProtocolError(k, "missing");
    const auto s = *protocol::read_numbers<3>(j, "seed_mm", -5000, 5000, "LPS mm");
    return Grow{{s[0], s[1], s[2]},
                protocol::read_finite(j["hu_min"], "hu_min", -1024, 32767),
                protocol::read_finite(j["hu_max"], "hu_max", -1024, 32767)};
  });
  const glm::dvec3 seed = g.seed;
  const double lo = g.lo, hi = g.hi;
  asio::post(encoders_, [this, id, seed, lo, hi, reply] {
    try {
      reply(json_response(
          201, describe(volumes_->grow_vessels(id, seed, lo, hi), config_.runs_patient_identity)));
    } catch (...) {
      reply(error_response(api_error(std::current_exception(), "vessels of " + id)));
    }
  });
}

// The first frame the spec would stream (or frame N of it: ?frame=N, its noise and its time,
// (N - 1) / fps), made by the simulation's frame function as a session's frames are: planned,
// rendered and exposed on the render thread, developed and encoded on an encoder.
void Server::render_once(const Request& req, Reply reply) {
  const protocol::SessionSpec spec = spec_from(req.body);
  // A session's mask is an earlier frame of its own: one image has none to subtract.
  if (spec.subtraction && *spec.subtraction != protocol::Subtraction::off)
    throw ApiError(ErrorCode::bad_request, "subtraction",
                   "a one-shot render is one native frame: subtraction needs a session's mask "
                   "(an earlier frame); leave it off here");
  std::uint64_t number = 1;
  const auto query = parse_query(req.query);
  if (auto f = query.find("frame"); f != query.end()) {
    const auto v = protocol::finite_number(f->second);
    if (!v || *v < 1 || *v > 1e9 || *v != std::floor(*v))
      throw ApiError(ErrorCode::bad_request, "frame",
                     "'" + protocol::printable(f->second) + "' is not a frame number in 1..1e9");
    number = std::uint64_t(*v);
  }
  auto lease = volumes_->acquire(spec.volume.value_or("phantom"));
  const sim::SessionState s = initial_state(spec, lease->entry());
  // A bounded queue: one-shot renders share the render thread with every session's frames.
  if (renders_.fetch_add(1) >= config_.max_renders) {
    renders_--;
    throw ApiError(ErrorCode::busy, "",
                   "the server is rendering " + std::to_string(config_.max_renders) +
                       " one-shot frames already (--max-renders); try again shortly");
  }
  reply = [this, reply](Response r) {
    renders_--;
    reply(std::move(r));
  };
  const sim::FrameTime at{double(number - 1) / s.fps, number};
  render_->submit_frame([this, s, at, lease, reply](Renderer& r) {
    const VolumeEntry& e = lease->entry();
    auto f = std::make_shared<sim::Frame>();
    try {
      *f = sim::render_frame(r, e.gl_id, s, e.volume->grid.box_centre_lps(), at);
    } catch (const std::exception& ex) {
      return reply(error_response(
          ApiError(ErrorCode::internal, "render", protocol::printable(ex.what(), 400))));
    }
    metrics_.render_seconds.observe((f->render.render_ms + f->render.readback_ms) / 1e3);
    asio::post(encoders_, [s, at, f, reply]() {
      try {
        const sim::Developed d = sim::develop(std::move(*f), s, at.number);
        const EncodeOptions o{s.display.jpeg_quality, s.display.radiograph, d.window_lo,
                              d.window_hi};
        const auto bytes = encode_payload(d.image, s.display.format, o);
        auto numbers = [](const auto& list) {
          std::string out;
          for (double v : list) {
            char b[40];
            std::snprintf(b, sizeof b, "%s%.17g", out.empty() ? "" : ",", v);
            out += b;
          }
          return out;
        };
        char ms[32];
        std::snprintf(ms, sizeof ms, "%.3f", f->render.render_ms + f->render.readback_ms);
        Response out{
            200,
            content_type(s.display.format),
            std::string(bytes.begin(), bytes.end()),
            {{"X-Fluoro-Width", std::to_string(s.detector.cols)},
             {"X-Fluoro-Height", std::to_string(s.detector.rows)},
             {"X-Fluoro-Format", protocol::to_string(s.display.format)},
             {"X-Fluoro-Render-Ms", ms},
             {"X-Fluoro-Projection", numbers(f->plan.projection.matrix())},
             {"X-Fluoro-Frame", std::to_string(at.number)},
             // One pulse's reference air kerma (mGy) and dose-area product (Gy cm^2).
             {"X-Fluoro-Pulse-Dose", numbers(std::array{f->exposure.pulse.kerma_irp_ugy / 1000,
                                                        f->exposure.pulse.dap_ugy_cm2 / 1e6})}}};
        if (!f->tips.empty()) {
          json tips = json::array();
          for (const auto& t : f->tips) tips.push_back({{"id", t.id}, {"px", t.px}});
          out.headers.emplace_back("X-Fluoro-Tips", protocol::dump(tips));
        }
        reply(std::move(out));
      } catch (const std::exception& ex) {
        reply(error_response(
            ApiError(ErrorCode::internal, "encode", protocol::printable(ex.what(), 400))));
      }
    });
  });
}

}  // namespace fluoro::server
