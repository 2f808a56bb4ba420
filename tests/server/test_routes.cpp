// The REST routes in process (server/src/api.cpp through Server::handle, no sockets): statuses,
// error bodies naming the field, access by role, a session's life. And the request-target
// helpers they rest on (routing.h). Renders on the test machine's GL (llvmpipe here).
#include <chrono>
#include <future>
#include <thread>

#include <gtest/gtest.h>
#include <boost/asio/executor_work_guard.hpp>
#include <nlohmann/json.hpp>

#include "routes.h"
#include "routing.h"
#include "server.h"

namespace fluoro::server {
namespace {
using nlohmann::json;

TEST(Routing, PathsQueriesAndRoutesComeApart) {
  EXPECT_EQ(split_path("/v1//sessions/x/"), (std::vector<std::string>{"v1", "sessions", "x"}));
  EXPECT_EQ(url_decode("%41+b%zz%4"), "A b%zz%4");  // malformed escapes stay
  const auto q = parse_query("a=1&b=%20&a=3&flag");
  EXPECT_EQ(q.at("a"), "3");  // the last of a repeated key
  EXPECT_EQ(q.at("b"), " ");
  const RouteMatch ws = match_route("/v1/sessions/s42/ws");
  ASSERT_TRUE(ws.route);
  EXPECT_EQ(ws.route->stream(), Body::websocket);
  EXPECT_EQ(ws.params, (std::vector<std::string>{"s42"}));
  const RouteMatch run = match_route("/v1//sessions/s42/runs/3/");
  ASSERT_TRUE(run.route);
  EXPECT_EQ(run.route->path, "/v1/sessions/{id}/runs/{run}");
  EXPECT_EQ(run.params, (std::vector<std::string>{"s42", "3"}));
  EXPECT_EQ(match_route("/v1/volumes/upload").route->handler, Handler::upload);  // not an {id}
  EXPECT_FALSE(match_route("/v2/sessions/s42/ws").route);
  EXPECT_FALSE(match_route("/v1/sessions/s42/ws/x").route);
}

// What the network side asks of the table before a handler runs: the token, and the body.
TEST(Routing, TheTableSaysWhoNeedsATokenAndHowABodyIsRead) {
  auto token = [](const std::string& method, const std::string& path) {
    return needs_token(match_route(path), path, method);
  };
  EXPECT_FALSE(token("GET", "/healthz"));
  EXPECT_FALSE(token("DELETE", "/healthz"));  // its 405 too: the route is open to all
  EXPECT_FALSE(token("GET", "/app.js"));      // the page's files
  EXPECT_FALSE(token("GET", "/"));
  EXPECT_TRUE(token("POST", "/app.js"));
  EXPECT_TRUE(token("GET", "/metrics"));
  EXPECT_TRUE(token("GET", "//metrics"));  // the route, however it is spelt
  EXPECT_TRUE(token("GET", "/v1"));
  EXPECT_TRUE(token("GET", "/v1/no-such-route"));
  EXPECT_TRUE(token("GET", "/v1/sessions/s1/ws"));
  auto body = [](const std::string& method, const std::string& path) {
    return body_of(match_route(path), method);
  };
  EXPECT_EQ(body("POST", "/v1/sessions"), Body::session);
  EXPECT_EQ(body("PATCH", "/v1/sessions/s1"), Body::session);
  EXPECT_EQ(body("POST", "/v1/render"), Body::session);
  EXPECT_EQ(body("POST", "/v1/volumes"), Body::json);
  EXPECT_EQ(body("PUT", "/v1/volumes/upload"), Body::upload);
  EXPECT_EQ(body("GET", "/v1/sessions/s1/mjpeg"), Body::mjpeg);
  EXPECT_EQ(body("POST", "/v1/sessions/s1"), Body::none);  // a method the route lacks: 405
  EXPECT_EQ(body("POST", "/v1/nothing"), Body::none);
}

// One in-process server on a small phantom, its io threads running (sessions tick on them).
class Routes : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    Config c;
    c.phantom_dims = {32, 32, 30};
    c.port = 0;
    ioc_ = new boost::asio::io_context(1);
    work_ = new Work(ioc_->get_executor());
    server_ = new Server(c, *ioc_);
    io_ = std::thread([] { ioc_->run(); });
  }
  static void TearDownTestSuite() {
    server_->shutdown("tests over");
    delete work_;
    ioc_->stop();
    io_.join();
    delete server_;
    delete ioc_;
  }

  static Response call(const std::string& method, const std::string& path,
                       const std::string& body = "", Principal who = {}) {
    Request r;
    r.method = method;
    r.path = path;
    r.body = body;
    r.who = std::move(who);
    auto done = std::make_shared<std::promise<Response>>();
    server_->handle(r, [done](Response res) { done->set_value(std::move(res)); });
    auto f = done->get_future();
    if (f.wait_for(std::chrono::seconds(60)) != std::future_status::ready) {
      ADD_FAILURE() << method << " " << path << ": no reply in 60 s";
      return {};
    }
    return f.get();
  }
  // The error body's code and field, checked as one string ("bad_request pose").
  static std::string error_of(const Response& r) {
    const json j = json::parse(r.body);
    return j["error"]["code"].get<std::string>() + " " + j["error"]["field"].get<std::string>();
  }

  using Work = boost::asio::executor_work_guard<boost::asio::io_context::executor_type>;
  static inline boost::asio::io_context* ioc_ = nullptr;
  static inline Work* work_ = nullptr;
  static inline Server* server_ = nullptr;
  static inline std::thread io_;
};

TEST_F(Routes, UnknownRoutesAndMethodsAreRefusedByName) {
  EXPECT_EQ(call("GET", "/healthz").status, 200);
  const Response root = call("GET", "/v1");
  EXPECT_EQ(root.status, 200);
  EXPECT_EQ(json::parse(root.body)["service"], "fluorod");
  const Response none = call("GET", "/v2/anything");
  EXPECT_EQ(none.status, 404);
  EXPECT_EQ(error_of(none), "not_found ");
  EXPECT_NE(none.body.find("the API is under /v1"), std::string::npos) << none.body;
  const Response method = call("DELETE", "/healthz");
  EXPECT_EQ(method.status, 405);
  EXPECT_NE(method.body.find("allowed: GET"), std::string::npos) << method.body;
}

// A method a route does not have: 405, its Allow header listing exactly the route's methods
// (RFC 9110 15.5.6), in the message too. Every route of the table, the streams' included.
TEST_F(Routes, AMethodARouteLacksIsRefusedWithItsAllowHeader) {
  for (const Route& route : routes()) {
    std::string path;  // the template, each parameter filled in
    for (const std::string& seg : split_path(std::string(route.path)))
      path += "/" + (seg.front() == '{' ? "x7" : seg);
    std::vector<std::string> want;
    for (const MethodRule& m : route.methods) want.emplace_back(m.method);
    for (const char* method : {"GET", "POST", "PUT", "PATCH", "DELETE", "HEAD", "BREW"}) {
      if (route.rule(method)) continue;
      const Response r = call(method, path);
      EXPECT_EQ(r.status, 405) << method << " " << path;
      std::vector<std::string> allow;
      for (const auto& [k, v] : r.headers)
        if (k == "Allow")
          for (std::size_t at = 0; at <= v.size();) {
            const std::size_t comma = std::min(v.find(", ", at), v.size());
            allow.push_back(v.substr(at, comma - at));
            at = comma + 2;
          }
      EXPECT_EQ(allow, want) << method << " " << path;
      EXPECT_NE(r.body.find("allowed: " + allowed_methods(route)), std::string::npos) << r.body;
    }
  }
  const Response session = call("PUT", "/v1/sessions/s1");
  ASSERT_EQ(session.headers.size(), 1u);
  EXPECT_EQ(session.headers[0],
            (std::pair<std::string, std::string>{"Allow", "GET, PATCH, DELETE"}));
}

TEST_F(Routes, ATraineeMayNotDoAnOperatorsWork) {
  const Principal trainee{"trainee-1", Role::trainee};
  const Response metrics = call("GET", "/metrics", "", trainee);
  EXPECT_EQ(metrics.status, 403);
  EXPECT_NE(metrics.body.find("an operator token may"), std::string::npos) << metrics.body;
  EXPECT_EQ(call("DELETE", "/v1/volumes/phantom", "", trainee).status, 403);
  EXPECT_EQ(call("GET", "/v1/volumes/phantom", "", trainee).status, 200);
  EXPECT_EQ(call("GET", "/metrics").status, 200);
}

TEST_F(Routes, BadBodiesNameTheirField) {
  EXPECT_EQ(error_of(call("POST", "/v1/sessions", R"({"pose":{"sod_mm":2000}})")),
            "bad_request pose");
  EXPECT_EQ(error_of(call("POST", "/v1/sessions", R"({"method":"magic"})")), "bad_request method");
  EXPECT_EQ(error_of(call("POST", "/v1/sessions", R"({"fps":"fast"})")), "bad_request fps");
  EXPECT_EQ(call("POST", "/v1/sessions", "{not json").status, 400);
  EXPECT_EQ(error_of(call("POST", "/v1/sessions", R"({"volume":"nope"})")).substr(0, 9),
            "not_found");
}

// Every method renders one-shot through the route, the paper's seed included (its cost once
// counted as infinite, so every seed request was refused).
TEST_F(Routes, EveryMethodRendersOneShot) {
  for (const char* m : {"seed", "slices", "raymarch", "siddon", "slices-cpu"}) {
    const Response r =
        call("POST", "/v1/render",
             std::string(R"({"format":"float32","detector":{"cols":32,"rows":32},)") +
                 R"("method":")" + m + "\"}");
    EXPECT_EQ(r.status, 200) << m << ": " << r.body;
    EXPECT_EQ(r.body.size(), 32u * 32u * 4u) << m;
  }
}

// The volume bodies, read through protocol/fields.h since this issue: hostile bytes get a
// refusal naming the field, and the server serves on.
TEST_F(Routes, HostileVolumeBodiesAreRefusedByField) {
  const std::string grow = "/v1/volumes/phantom/vessels";
  const std::vector<std::pair<std::string, std::string>> vessels = {
      {"{\"\xff\xfe\":1}", "bad_request "},                                     // invalid UTF-8
      {R"({"seed_mm":[0,0,0],"hu_min":0,"hu_max":1,"x":1})", "bad_request x"},  // unknown
      {R"({"seed_mm":[0,0,0],"hu_min":1e999,"hu_max":1})", "bad_request "},     // not a double
      {R"({"seed_mm":[0,0,1e308],"hu_min":0,"hu_max":1})", "bad_request seed_mm[2]"},
      {R"({"seed_mm":[0,0,0,0],"hu_min":0,"hu_max":1})", "bad_request seed_mm"},
      {R"({"seed_mm":"0,0,0","hu_min":0,"hu_max":1})", "bad_request seed_mm"},
      {R"({"seed_mm":[0,0,0],"hu_max":1})", "bad_request hu_min"},  // missing
      {R"({"seed_mm":[0,0,0],"hu_min":-99999,"hu_max":1})", "bad_request hu_min"},
      {"[1,2,3]", "bad_request "},
      {std::string(1 << 16, '['), "bad_request "},  // deep nesting
  };
  for (const auto& [body, want] : vessels) {
    const Response r = call("POST", grow, body);
    EXPECT_EQ(r.status, 400) << body.substr(0, 60);
    EXPECT_EQ(error_of(r), want) << body.substr(0, 60);
  }
  EXPECT_EQ(error_of(call("POST", "/v1/volumes", R"({"path":7})")), "bad_request path");
  EXPECT_EQ(error_of(call("POST", "/v1/volumes", R"({"series":"a"})")), "bad_request path");
  EXPECT_EQ(error_of(call("POST", "/v1/volumes", R"({"path":"a","labels":[1]})")),
            "bad_request labels");
  EXPECT_EQ(error_of(call("POST", "/v1/volumes", "{\"path\":\"\xc3\x28\"}")).substr(0, 11),
            "bad_request");
  EXPECT_EQ(call("GET", "/healthz").status, 200);  // and it serves on
}

TEST_F(Routes, ASessionIsCreatedChangedSeenByItsOwnerAndDeleted) {
  const Principal owner{"trainee-1", Role::trainee}, other{"trainee-2", Role::trainee};
  const Response made =
      call("POST", "/v1/sessions", R"({"detector":{"cols":32,"rows":32}})", owner);
  ASSERT_EQ(made.status, 201) << made.body;
  const std::string id = json::parse(made.body)["id"];
  const std::string at = "/v1/sessions/" + id;
  EXPECT_EQ(call("GET", at, "", other).status, 404);  // another trainee cannot tell it exists
  EXPECT_EQ(call("GET", at).status, 200);             // an operator can

  const Response patched = call("PATCH", at, R"({"beam":{"kvp":70},"subtraction":"dsa"})", owner);
  ASSERT_EQ(patched.status, 200) << patched.body;
  const json s = json::parse(patched.body);
  EXPECT_EQ(s["beam"]["kvp"], 70);
  EXPECT_EQ(s["subtraction"], "dsa");
  EXPECT_EQ(s["detector"]["cols"], 32);  // kept

  // A refused PATCH changes nothing.
  EXPECT_EQ(error_of(call("PATCH", at, R"({"beam":{"kvp":90},"pose":{"sod_mm":5000}})", owner)),
            "bad_request pose");
  EXPECT_EQ(json::parse(call("GET", at, "", owner).body)["beam"]["kvp"], 70);

  EXPECT_EQ(call("DELETE", at, "", owner).status, 204);
  EXPECT_EQ(call("GET", at, "", owner).status, 404);
  EXPECT_EQ(call("DELETE", at, "", owner).status, 404);  // never silence
}

}  // namespace
}  // namespace fluoro::server
