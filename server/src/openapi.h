// docs/openapi.yaml as JSON, built into fluorod (server/embed_openapi.py) and served at
// GET /v1/openapi.json: the spec of exactly this build.
#pragma once

#include <string>

namespace fluoro::server {

const std::string& openapi_json();

}  // namespace fluoro::server
