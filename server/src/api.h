// What the REST API's files share (private to api*.cpp): the answers' JSON bodies and the
// readers of the request bodies, every refusal an ApiError.
#pragma once

#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/messages.h"
#include "server.h"

namespace fluoro::server::api {

Response json_response(int status, const nlohmann::json& j);
// A volume as GET /v1/volumes lists it; patient_identity: whose name its recorded runs carry
// (fluorod --runs-identity; the reason when the operator allowed the patient's but its tags did
// not pass).
nlohmann::json describe(const VolumeEntry& e, bool patient_identity);
// GET /v1/volumes/{id}/vessels: the axes computed when the volume's labels were set.
nlohmann::json vessels_of(const std::optional<VolumeEntry>& e, const std::string& id);
// A body's session spec (POST /v1/sessions, PATCH, POST /v1/render); ApiError when refused.
protocol::SessionSpec spec_from(const std::string& body);
// Answers a registry result: the entry (201 new, 200 already loaded) or the refusal.
VolumeRegistry::Done reply_loaded(const Reply& reply, bool patient_identity);
// A session's runs (GET /v1/sessions/{id}/runs), and the budget they share with the others.
nlohmann::json runs_of(const Session& s, const RecordingBudget& budget);

// The protocol's field readers (fields.h), their refusals as ApiErrors with the same texts.
template <class F>
auto read_fields(F&& f) {
  try {
    return f();
  } catch (const protocol::ProtocolError& e) {
    throw ApiError(ErrorCode::bad_request, e.field(), e.reason());
  }
}

}  // namespace fluoro::server::api
