// The REST API's bodies (api.h): the JSON answers that describe volumes, vessels and runs, and
// the session spec a body holds.
#include "api.h"

#include "fluoro/protocol/json_text.h"

namespace fluoro::server::api {
using nlohmann::json;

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
  for (const Recorder::Summary& r : s.runs().list()) {
    json j = run_fields(r);
    j.update({{"air_kerma_mgy", r.air_kerma_mgy},
              {"dap_gy_cm2", r.dap_gy_cm2},
              {"bytes", r.bytes},
              {"recording", s.recording_into(r)},
              {"truncated", r.truncated},
              {"dicom", "/v1/sessions/" + s.id() + "/runs/" + std::to_string(r.run)}});
    list.push_back(std::move(j));
  }
  return {{"runs", list},
          {"recording_budget_bytes", budget.cap},
          {"recording_used_bytes", budget.used.load()}};
}

}  // namespace fluoro::server::api
