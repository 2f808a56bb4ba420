// The routes that start work off the io threads (api.h): a session, a one-shot render through
// the simulation's frame function, a run's DICOM file, loads, uploads and grown vessels.
#include <array>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <iterator>

#include <boost/asio/post.hpp>

#include "api.h"
#include "fluoro/dicom/run.h"
#include "fluoro/protocol/fields.h"
#include "fluoro/protocol/json_text.h"
#include "fluoro/sim/frame.h"
#include "fluoro/sim/payload.h"
#include "log.h"
#include "pacs.h"
#include "routing.h"
#include "session/run_store.h"

namespace fluoro::server {
namespace asio = boost::asio;
using nlohmann::json;
using namespace api;

sim::SessionState Server::initial_state(const protocol::SessionSpec& spec,
                                        const VolumeEntry& volume) const {
  sim::SessionState s;
  s.fps = config_.default_fps;
  sim::with_anatomy(s, volume);
  s = sim::merged(s, spec);
  sim::check_cost(s, volume.volume->grid.dims, limits());
  return s;
}

namespace {

// POST ...?continues=ID of a record a session here has.
ApiError live_here(const std::string& record, const std::string& session) {
  return ApiError(ErrorCode::conflict, "continues",
                  "record '" + protocol::printable(record) + "' is session " + session +
                      "'s, live on this node: connect to it again (/v1/sessions/" + session +
                      "/ws)");
}

}  // namespace

std::shared_ptr<const Continued> Server::continued(const Request& req) {
  const auto q = parse_query(req.query);
  const auto c = q.find("continues");
  if (c == q.end()) return nullptr;
  const std::string& id = c->second;
  if (const auto live = session_for_record(id, req.who)) throw live_here(id, live->id());
  std::optional<json> record;
  try {
    record = records_.take_over(id, req.who.name);
  } catch (const std::exception& e) {  // the database is away: a session afresh, said so
    FLUORO_LOG(warn, "a session to continue " << protocol::printable(id)
                                              << " starts afresh: " << e.what());
    return nullptr;
  }
  // None (or another's, or ended): a session afresh, as before there were records.
  if (!record) return nullptr;
  try {
    return std::make_shared<const Continued>(std::make_shared<const json>(std::move(*record)));
  } catch (const std::exception& e) {
    FLUORO_LOG(error,
               "record " << protocol::printable(id)
                         << ": its checkpoint is not a record's; a session afresh: " << e.what());
    return nullptr;
  }
}

void Server::create_session(const Request& req, const Reply& reply) {
  const protocol::SessionSpec spec = spec_from(req.body);
  auto lease = volumes_->acquire(spec.volume.value_or("phantom"));
  const sim::SessionState initial = initial_state(spec, lease->entry());
  {
    std::lock_guard lock(mutex_);  // asked again below: the database is not asked in vain
    if (int(sessions_.size()) >= config_.max_sessions)
      throw ApiError(
          ErrorCode::too_many_sessions, "",
          "the server is at its limit of " + std::to_string(config_.max_sessions) + " sessions");
  }
  const std::shared_ptr<const Continued> before = continued(req);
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
        config_.runs_patient_identity,
        run_store_};
    if (before)  // two posts to continue one record: the first has it
      for (const auto& [other, live] : sessions_)
        if (live->record_id() == before->id) throw live_here(before->id, other);
    s = std::make_shared<Session>(id, deps, std::move(lease), initial, req.who.name, before);
    sessions_[id] = s;
  }
  metrics_.sessions_created++;
  s->start();
  FLUORO_EVENT(info, "session_created", session_fields(s->id()),
               "session created on volume "
                   << s->volume_id() << (req.who.name.empty() ? "" : " for " + req.who.name)
                   << (before ? ", continuing record " + before->id : std::string()));
  reply({201, "application/json", s->describe(), {{"Location", "/v1/sessions/" + s->id()}}});
}

namespace {

// A run's number from the path: 1 to 999999, or 0.
int run_number(const std::string& which) {
  const bool digits =
      !which.empty() && which.size() <= 6 &&
      std::all_of(which.begin(), which.end(), [](char c) { return c >= '0' && c <= '9'; });
  return digits ? std::stoi(which) : 0;
}

std::string attachment(const std::string& id, int number) {
  return "attachment; filename=\"fluoro-" + id + "-run" + std::to_string(number) + ".dcm\"";
}

// A file kept by the run store, whole; nullopt when it went meanwhile (the budget took it).
std::optional<std::string> read_kept(const std::string& path) {
  std::ifstream in(path, std::ios::binary);  // the store's own file, named by the store
  if (!in) return std::nullopt;
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw std::runtime_error("a recorded run could not be read from the disk");
  return bytes;
}

// On the DICOM thread: the file `read` gives, as `shown`'s run `number` (an attachment); what
// it throws as the refusal, and nullopt as 404 saying `gone`.
void reply_file(asio::thread_pool& pool, Slot slot, const Reply& reply, const std::string& shown,
                int number, std::function<std::optional<std::string>()> read, std::string gone) {
  asio::post(pool, [slot = std::move(slot), reply, shown, number, read = std::move(read),
                    gone = std::move(gone)] {
    try {
      std::optional<std::string> bytes = read();
      if (!bytes) throw ApiError(ErrorCode::not_found, "run", gone);
      reply({200,
             "application/dicom",
             std::move(*bytes),
             {{"Content-Disposition", attachment(shown, number)}},
             slot});
    } catch (...) {
      reply(error_response(api_error(std::current_exception(), "run")));
    }
  });
}

}  // namespace

// A file being written (or read from the disk) holds about twice its run: two at a time,
// counted until sent, on a thread of their own.
Slot Server::dicom_slot() {
  if (downloads_->fetch_add(1) >= kMaxRunDownloads) {
    (*downloads_)--;
    throw ApiError(ErrorCode::busy, "",
                   "two DICOM files are being written already; try again shortly");
  }
  return Slot(nullptr, [n = downloads_](void*) { (*n)--; });
}

namespace {

// Run `number` of a record's runs, or null.
const json* run_of(const json& record, int number) {
  if (!record.contains("runs")) return nullptr;
  for (const json& run : record["runs"])
    if (run.value("run", 0) == number) return &run;
  return nullptr;
}

}  // namespace

// Where a run not here went: the node that recorded it, when the record says it was another.
std::string Server::recorded_elsewhere(const json& record, int number) const {
  const json* run = run_of(record, number);
  if (!run || !run->contains("recorded_on") || (*run)["recorded_on"] == config_.node_id) return "";
  return "; it was recorded on node '" + (*run)["recorded_on"].get<std::string>() +
         "', whose --state-dir keeps its file" +
         (pacs_ ? std::string(", and the PACS does not have it (yet)")
                : std::string(" (with --pacs, the PACS would too)"));
}

bool Server::send_from_pacs(const json& record, int number, const std::string& shown,
                            const Reply& reply) {
  const json* run = run_of(record, number);
  if (!pacs_ || !run || !run->contains("series_uid") || !run->contains("sop_uid")) return false;
  const std::string study = record.at("dicom").value("study_uid", ""),
                    series = (*run)["series_uid"], sop = (*run)["sop_uid"];
  const std::string elsewhere = recorded_elsewhere(record, number);
  reply_file(
      dicom_writer_, dicom_slot(), reply, shown, number,
      [pacs = pacs_, study, series, sop, shown, number] {
        try {
          return pacs->retrieve(study, series, sop);
        } catch (const std::exception& e) {
          throw ApiError(ErrorCode::busy, "",
                         "run " + std::to_string(number) + " of " + shown +
                             " is not on this node, and the PACS could not give it: " + e.what() +
                             "; try again shortly");
        }
      },
      shown + " has no run " + std::to_string(number) + " kept here" + elsewhere);
  return true;
}

void Server::download_run(const std::shared_ptr<Session>& s, const std::string& which,
                          const Reply& reply) {
  const int number = run_number(which);
  if (number > 0 && !s->runs().held(number)) {
    // Ended a second or more ago: its file is the store's (under the record's name).
    if (send_kept(s->runs().name(), number, s->id(), reply)) return;
    const json record = s->record();  // a run its node lost with the part before: the PACS's
    if (send_from_pacs(record, number, s->id(), reply)) return;
    throw ApiError(ErrorCode::not_found, "run",
                   "session " + s->id() + " has no run " + std::to_string(number) +
                       " with frames here (GET /v1/sessions/" + s->id() + "/runs lists them)" +
                       recorded_elsewhere(record, number));
  }
  if (number == 0)
    throw ApiError(ErrorCode::not_found, "run",
                   "session " + s->id() + " has no run '" + protocol::printable(which) +
                       "' (GET /v1/sessions/" + s->id() + "/runs lists them)");
  Slot slot = dicom_slot();
  // The run's frames are read (from the spool, with --state-dir) on the DICOM thread too.
  asio::post(dicom_writer_, [s, number, reply, slot] {
    try {
      std::optional<dicom::Run> run = s->runs().run(number);
      if (!run)
        throw ApiError(ErrorCode::not_found, "run",
                       "session " + s->id() + ": run " + std::to_string(number) +
                           " was dropped meanwhile (--max-recording-mib)");
      run->software_version = std::string("fluorod ") + build_version();
      Response r{200,
                 "application/dicom",
                 dicom::write_run(*run),
                 {{"Content-Disposition", attachment(s->id(), number)}},
                 slot};
      run.reset();  // the frames are in the file now
      reply(std::move(r));
    } catch (...) {
      reply(error_response(api_error(std::current_exception(), "run")));
    }
  });
}

bool Server::send_kept(const std::string& name, int number, const std::string& shown,
                       const Reply& reply) {
  std::string path;
  const auto has = run_store_ ? run_store_->has(name, number, &path) : RunStore::Has::none;
  if (has == RunStore::Has::none) return false;
  if (has == RunStore::Has::writing)
    throw ApiError(ErrorCode::busy, "",
                   "run " + std::to_string(number) + " of " + shown +
                       " is being written to the disk (it has just ended); try again shortly");
  reply_file(
      dicom_writer_, dicom_slot(), reply, shown, number, [path] { return read_kept(path); },
      shown + ": run " + std::to_string(number) + " was removed meanwhile (--max-recording-mib)");
  return true;
}

void Server::download_record_run(const std::string& id, const std::string& which,
                                 const Principal& who, const Reply& reply) {
  if (const auto s = session_for_record(id, who)) return download_run(s, which, reply);
  const auto e = records_.find(id);
  if (!e || !who.may_see(e->owner))
    throw ApiError(ErrorCode::not_found, "id", "no record '" + protocol::printable(id) + "'");
  const int number = run_number(which);
  if (number > 0 && send_kept(id, number, id, reply)) return;
  const json record = json::parse(e->text);
  if (number > 0 && send_from_pacs(record, number, id, reply)) return;
  throw ApiError(ErrorCode::not_found, "run",
                 "record " + id + " has no run '" + protocol::printable(which) +
                     "' kept here (GET /v1/records/" + id +
                     " lists its runs; they are kept with --state-dir, the oldest going first "
                     "when --max-recording-mib is spent)" +
                     recorded_elsewhere(record, number));
}

void Server::download_rdsr(const std::string& id, const Principal& who, const Reply& reply) {
  dicom::DoseReport report = dose_report(json::parse(record_text(id, who)));
  report.software_version = std::string("fluorod ") + build_version();
  // A report of 4096 events takes about a second to write: it shares the runs' two slots, so
  // that asking again and again queues nothing.
  Slot slot = dicom_slot();
  asio::post(dicom_writer_, [report = std::move(report), id, reply, slot] {
    try {
      reply({200,
             "application/dicom",
             dicom::write_rdsr(report),
             {{"Content-Disposition", "attachment; filename=\"fluoro-" + id + "-rdsr.dcm\""}},
             slot});
    } catch (...) {
      reply(error_response(api_error(std::current_exception(), "rdsr")));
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
  if (spec.effects.temporal_filter.value_or(0) > 0)
    throw ApiError(ErrorCode::bad_request, "effects.temporal_filter",
                   "a one-shot render is one frame: the recursive filter needs a session's "
                   "earlier frames; leave it 0 here");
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
        const sim::EncodeOptions o{s.display.jpeg_quality, s.display.radiograph, d.window_lo,
                                   d.window_hi, s.effects.noise};
        const auto bytes = sim::encode_payload(d.image, s.display.format, o);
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
            sim::content_type(s.display.format),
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
