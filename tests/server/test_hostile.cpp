// Hostile input (docs/SECURITY.md): each attack gets a definite, well-formed answer and the
// daemon keeps serving.
//
// Sections:
//   Raw HTTP helpers ... (raw_http, status_of, body_of, valid_utf8, post_raw, alive)
//   Invalid UTF-8 ...... (InvalidUtf8AnywhereGetsAWellFormedErrorAndTheDaemonServesOn)
//   Limits ............. body, job, header (BodiesAndJobsOverTheirLimitsAreRefusedByName)
//   Volume files ....... (mha, VolumeFilesCannotReachOutsideTheRootBlockTheLoaderOrBeCutShort)
//   Races .............. delete vs attach (RacingDeletesAndAttachesEndWithADefiniteAnswer)
//   Tokens ............. (token_file, TokensDecideWhoMayDoWhatAndTraineesSeeOnlyTheirOwnSessions)
//   Origin and Host .... DNS rebinding, CSRF (OtherPagesAndOtherHostNamesCannotDriveTheServer)
//   Descriptor count ... (open_fds, used by the last test)
//   TLS ................ HTTPS, WSS (TlsServesHttpsAndWssOnOnePortToCurlAndTheCppClient)
//   Hostile clients .... slowloris, floods (HostileClientsDoNotStarveAGoodSession)
#include "support/daemon.h"

namespace fluoro::test {
namespace {

// ---- Raw HTTP helpers ----
// Bytes written as they are on a fresh connection; the whole answer, until the server closes
// or `timeout` passes.
std::string raw_http(const Daemon& d, const std::string& bytes,
                     std::chrono::milliseconds timeout = 5000ms) {
  boost::asio::io_context ioc;
  beast::tcp_stream s(ioc);
  connect(s, d);
  boost::asio::write(s.socket(), boost::asio::buffer(bytes));
  std::string got;
  std::array<char, 65536> buf{};
  const auto until = std::chrono::steady_clock::now() + timeout;
  std::function<void()> read = [&] {
    s.async_read_some(boost::asio::buffer(buf), [&](beast::error_code ec, std::size_t n) {
      got.append(buf.data(), n);
      if (!ec && std::chrono::steady_clock::now() < until) read();
    });
  };
  read();
  ioc.run_for(timeout);
  return got;
}

int status_of(const std::string& response) {
  return response.rfind("HTTP/1.", 0) == 0 && response.size() > 12 ? std::atoi(response.c_str() + 9)
                                                                   : 0;
}

std::string body_of(const std::string& response) {
  const auto at = response.find("\r\n\r\n");
  return at == std::string::npos ? "" : response.substr(at + 4);
}

bool valid_utf8(const std::string& s) { return protocol::printable(s, s.size() + 1) == s; }

std::string post_raw(const std::string& target, const std::string& body,
                     const std::string& extra = "", const std::string& host = "127.0.0.1") {
  return "POST " + target + " HTTP/1.1\r\nHost: " + host + "\r\nConnection: close\r\n" + extra +
         "Content-Type: application/json\r\nContent-Length: " + std::to_string(body.size()) +
         "\r\n\r\n" + body;
}

bool alive(const Daemon& d) {
  return ::kill(d.pid(), 0) == 0 && http_request(d.url(), "GET", "/healthz").status == 200;
}

// ---- Invalid UTF-8 ----
TEST(Hostile, InvalidUtf8AnywhereGetsAWellFormedErrorAndTheDaemonServesOn) {
  Daemon d({});
  struct Case {
    std::string name, request;
    int status;
  };
  const std::vector<Case> cases = {
      {"a byte >= 0x80 in a JSON body (the issue's 9 bytes)",
       post_raw("/v1/sessions", "{\"fps\":\xe9}"), 400},
      {"invalid UTF-8 in a key", post_raw("/v1/sessions", "{\"\xff\xfe\":1}"), 400},
      {"a lone continuation byte in a string", post_raw("/v1/volumes", "{\"path\":\"\x80\"}"), 400},
      {"raw bytes in the request target",
       "GET /v1/\xff\xfe\xfd HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n", 404},
      {"raw bytes in a session id",
       "GET /v1/sessions/\xc3\x28 HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n", 404},
      {"an upload's filename", post_raw("/v1/volumes/upload?filename=%FF%FE.txt&name=%C3%28", "x"),
       400},
      {"a WebSocket target",
       "GET /v1/sessions/\xff/ws HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: Upgrade\r\nUpgrade: "
       "websocket\r\n"
       "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
       404},
      {"a method with raw bytes",
       "P\xffST /v1/sessions HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n", 0},
  };
  for (const auto& c : cases) {
    const std::string r = raw_http(d, c.request);
    if (c.status) {
      EXPECT_EQ(status_of(r), c.status) << c.name << ": " << protocol::printable(r, 300);
      const std::string body = body_of(r);
      EXPECT_TRUE(valid_utf8(body)) << c.name;
      EXPECT_NO_THROW((void)json::parse(body).at("error").at("message"))
          << c.name << ": " << protocol::printable(body);
    }
    ASSERT_TRUE(alive(d)) << "the daemon died on " << c.name << ":\n" << d.log();
  }
  // The WebSocket: a control with a byte >= 0x80 after a valid text prefix, and a binary one.
  const std::string id = create_session(d.url(), R"({"fps":5,"detector":{"cols":32,"rows":32}})");
  boost::asio::io_context ioc;
  const auto ws = raw_websocket(ioc, d, id);
  ws->binary(true);
  ws->write(boost::asio::buffer(std::string("{\"type\":\"pose\",\"seq\":\xe9}")));
  ws->text(true);
  ws->write(boost::asio::buffer(std::string(R"({"type":"pose","seq":7,"x)") + "\xc3\xa9" + "\"}"));
  int errors = 0;
  for (int k = 0; k < 40 && errors < 2; ++k) {
    beast::flat_buffer b;
    ws->read(b);
    if (!ws->got_text()) continue;
    const std::string ev = beast::buffers_to_string(b.data());
    EXPECT_TRUE(valid_utf8(ev));
    if (json::parse(ev)["type"] == "error") ++errors;
  }
  EXPECT_EQ(errors, 2);
  EXPECT_TRUE(alive(d));
  EXPECT_EQ(d.log().find("terminate"), std::string::npos);
}

// ---- Limits ----
TEST(Hostile, BodiesAndJobsOverTheirLimitsAreRefusedByName) {
  Daemon d({});
  using P = std::pair<int, std::string>;
  // JSON routes take 64 KiB, a session spec or a one-shot render 1 MiB (its devices); only the
  // upload route takes --max-upload-mb.
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/volumes",
                                 "{\"pad\":\"" + std::string(100 << 10, 'x') + "\"}")),
            (P{413, "body"}));
  // Under 1 MiB it is read, but only devices may take a spec past 64 KiB: without, 413 as for
  // any JSON body; with devices, refused for what it says.
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/sessions",
                                 "{\"pad\":\"" + std::string(100 << 10, 'x') + "\"}")),
            (P{413, "body"}));
  EXPECT_EQ(
      refusal(http_request(d.url(), "POST", "/v1/sessions",
                           "{\"devices\":[],\"pad\":\"" + std::string(100 << 10, 'x') + "\"}")),
      (P{413, "body"}));  // an empty list buys no room
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/sessions",
                                 R"({"devices":[{"id":"w","kind":"guidewire","diameter_mm":0.5,)"
                                 R"("points":[[0,0,0],[1,0,0]]}],"pad":")" +
                                     std::string(100 << 10, 'x') + "\"}")),
            (P{400, "pad"}));
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/sessions",
                                 "{\"pad\":\"" + std::string(1100 << 10, 'x') + "\"}")),
            (P{413, "body"}));
  // A job over the cost budget: 4096^2 rays through siddon's voxel crossings.
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/render",
                                 R"({"method":"siddon","detector":{"cols":4096,"rows":4096}})")),
            (P{400, "detector"}));
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/sessions",
                                 R"({"method":"siddon","detector":{"cols":4096,"rows":4096}})")),
            (P{400, "detector"}));
  // A header over 16 KiB.
  const std::string big =
      "GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Pad: " + std::string(20 << 10, 'a') +
      "\r\n\r\n";
  EXPECT_EQ(status_of(raw_http(d, big)), 400);
  // Session ids are 128 random bits.
  const std::string id = create_session(d.url(), "{}");
  EXPECT_EQ(id.size(), 33u) << id;
  EXPECT_EQ(id.find_first_not_of("0123456789abcdef", 1), std::string::npos) << id;
  EXPECT_TRUE(alive(d));
}

// ---- Volume files ----
// A MetaImage header whose voxels live in `data` (LOCAL: inline, then `inline_bytes` bytes).
std::string mha(const std::string& data, const std::string& dims = "8 8 8",
                std::size_t inline_bytes = 0) {
  return "ObjectType = Image\nNDims = 3\nDimSize = " + dims +
         "\nElementType = MET_SHORT\nElementDataFile = " + data + "\n" +
         std::string(inline_bytes, '\0');
}

TEST(Hostile, VolumeFilesCannotReachOutsideTheRootBlockTheLoaderOrBeCutShort) {
  DataRoot data;
  std::ofstream(data.outside / "voxels.raw", std::ios::binary) << std::string(1024, '\x01');
  std::ofstream(data.root / "points_out.mhd") << mha("../outside/voxels.raw");
  std::ofstream(data.root / "absolute_out.mhd") << mha("/etc/passwd");
  ASSERT_EQ(::mkfifo((data.root / "fifo.nii").c_str(), 0600), 0);
  ASSERT_EQ(::mkfifo((data.root / "fifo.raw").c_str(), 0600), 0);
  std::ofstream(data.root / "fifo_data.mhd") << mha("fifo.raw");
  std::ofstream(data.root / "bomb.mha", std::ios::binary) << mha("LOCAL", "4096 4096 4096", 64);
  // A real volume, whole and cut at 40 % (plain and gzip).
  const VolumeGrid grid = Phantom::grid({32, 32, 30}, glm::dvec3(0.0));
  const Volume ph = Phantom::thorax().voxelize(grid);
  for (const char* name : {"good.nii", "cut.nii", "cut.nii.gz"})
    write_volume(ph, (data.root / name).string());
  for (const char* name : {"cut.nii", "cut.nii.gz"})
    fs::resize_file(data.root / name, fs::file_size(data.root / name) * 4 / 10);
  Daemon d({"--data-root", data.root.string(), "--max-upload-mb", "4"});
  using P = std::pair<int, std::string>;
  std::vector<std::string> bodies;
  auto load = [&](const std::string& path) {
    const auto r = http_request(d.url(), "POST", "/v1/volumes", json{{"path", path}}.dump(),
                                "application/json", 10);
    bodies.push_back(r.body);
    return refusal(r);
  };
  EXPECT_EQ(load("points_out.mhd"), (P{403, "path"}));
  EXPECT_EQ(load("absolute_out.mhd"), (P{403, "path"}));
  EXPECT_EQ(load("fifo.nii"), (P{403, "path"}));  // never opened: it would block the loader
  EXPECT_EQ(load("fifo_data.mhd"), (P{403, "path"}));
  EXPECT_EQ(load("bomb.mha"), (P{422, "path"}));  // 68 G voxels declared: refused before reading
  EXPECT_NE(bodies.back().find("--max-voxels"), std::string::npos) << bodies.back();
  EXPECT_EQ(load("cut.nii"), (P{422, "path"}));
  EXPECT_NE(bodies.back().find("truncated"), std::string::npos) << bodies.back();
  EXPECT_EQ(load("cut.nii.gz"), (P{422, "path"}));
  EXPECT_NE(bodies.back().find("truncated"), std::string::npos) << bodies.back();
  EXPECT_EQ(load("garbage.nii"), (P{422, "path"}));
  // Uploads carry their voxels inline: a header naming any file is refused.
  auto upload = [&](const std::string& name, const std::string& bytes) {
    const auto r = http_request(d.url(), "POST", "/v1/volumes/upload?filename=" + name, bytes,
                                "application/octet-stream", 10);
    bodies.push_back(r.body);
    return refusal(r);
  };
  EXPECT_EQ(upload("environ.mha", mha("/proc/self/environ")), (P{422, "body"}));
  EXPECT_EQ(upload("zero.mha", mha("/dev/zero")), (P{422, "body"}));
  EXPECT_EQ(upload("passwd.nrrd",
                   "NRRD0004\ntype: short\ndimension: 3\nsizes: 8 8 8\nencoding: raw\nendian: "
                   "little\ndata file: /etc/passwd\n"),
            (P{422, "body"}));
  EXPECT_NE(bodies.back().find("inline"), std::string::npos) << bodies.back();
  // MetaIO spun for good on a negative NDims (the fuzzer's find): refused before it reads.
  EXPECT_EQ(upload("spin.mha",
                   "ObjectType = Image\nNDims = -1\nDimSize = 4 4 4\nElementType = "
                   "MET_SHORT\nElementDataFile = LOCAL\n"),
            (P{422, "body"}));
  std::ifstream cut(data.root / "cut.nii", std::ios::binary);
  EXPECT_EQ(upload("cut.nii", std::string((std::istreambuf_iterator<char>(cut)),
                                          std::istreambuf_iterator<char>())),
            (P{422, "body"}));
  // A folder of two series: the answer asks for one but names no UID (a study's identity).
  const fs::path chest = fs::path(data_dir()) / "ct" / "chest_ct_lidc_idri_0001";
  const fs::path abdomen = fs::path(data_dir()) / "ct" / "abdomen_ct_pancreatic_ct_cbct_seg_001";
  if (fs::is_directory(chest) && fs::is_directory(abdomen)) {
    fs::create_directories(data.root / "mixed");
    for (const fs::path& dir : {chest, abdomen}) {
      int k = 0;
      for (const auto& e : fs::recursive_directory_iterator(dir))
        if (e.path().extension() == ".dcm" && k++ < 2)
          fs::copy_file(e.path(), data.root / "mixed" /
                                      (dir.filename().string() + e.path().filename().string()));
    }
    EXPECT_EQ(load("mixed"), (P{422, "path"}));
    EXPECT_NE(bodies.back().find("fluoro info FOLDER lists them"), std::string::npos)
        << bodies.back();
    EXPECT_EQ(bodies.back().find("1.3.6.1"), std::string::npos)
        << "a DICOM UID in: " << bodies.back();
  } else {
    std::printf("real CT absent: the two-series case was not run\n");
  }
  // Nothing refused stayed loaded, and no answer named the server's folders.
  EXPECT_EQ(get_json(d.url(), "/v1/volumes")["volumes"].size(), 1u);
  for (const auto& b : bodies) {
    EXPECT_EQ(b.find(data.root.string()), std::string::npos) << b;
    EXPECT_EQ(b.find("/tmp/"), std::string::npos) << b;
  }
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/volumes", R"({"path":"good.nii"})")).first,
            201);
  EXPECT_TRUE(alive(d));
}

// ---- Races ----
TEST(Hostile, RacingDeletesAndAttachesEndWithADefiniteAnswer) {
  Daemon d({});
  for (int k = 0; k < 8; ++k) {
    const std::string id =
        create_session(d.url(), R"({"fps":10,"detector":{"cols":32,"rows":32}})");
    int a = 0, b = 0;
    std::thread t([&] {
      a = http_request(d.url(), "DELETE", "/v1/sessions/" + id, "", "application/json", 5).status;
    });
    b = http_request(d.url(), "DELETE", "/v1/sessions/" + id, "", "application/json", 5).status;
    t.join();
    EXPECT_EQ(std::min(a, b), 204) << "round " << k;
    EXPECT_EQ(std::max(a, b), 404) << "round " << k;
  }
  // A WebSocket attaching while its session ends: refused (404), or told "closing" and closed.
  int refused = 0, closed = 0;
  for (int k = 0; k < 8; ++k) {
    const std::string id =
        create_session(d.url(), R"({"fps":10,"detector":{"cols":32,"rows":32}})");
    std::thread t(
        [&] { http_request(d.url(), "DELETE", "/v1/sessions/" + id, "", "application/json", 5); });
    boost::asio::io_context ioc;
    RawWebSocket ws(ioc);
    bool done = false;
    try {
      connect(beast::get_lowest_layer(ws), d);
      ws.handshake("127.0.0.1", "/v1/sessions/" + id + "/ws");
    } catch (const std::exception&) {
      ++refused;
      done = true;
    }
    if (!done) {
      beast::flat_buffer buf;
      std::function<void()> read = [&] {
        ws.async_read(buf, [&](beast::error_code ec, std::size_t) {
          if (ec) {
            done = true;
            return;
          }
          buf.consume(buf.size());
          read();
        });
      };
      read();
      ioc.run_for(5s);
      closed += done;
    }
    t.join();
    EXPECT_TRUE(done) << "round " << k << ": the WebSocket neither refused nor closed";
  }
  std::printf("attach during delete: %d refused, %d closed\n", refused, closed);
  EXPECT_TRUE(alive(d));
}

// ---- Tokens ----
TEST(Hostile, TokensDecideWhoMayDoWhatAndTraineesSeeOnlyTheirOwnSessions) {
  const fs::path dir = scratch("auth");
  Daemon d({"--auth-token-file", token_file(dir).string(), "--data-root", dir.string()});
  const std::string op = "op-0123456789abcdef", alice = "alice-0123456789abcdef",
                    bob = "bob-0123456789abcdef";
  auto as = [&](const std::string& token, const std::string& method, const std::string& target,
                const std::string& body = "") {
    return http_request(d.url(), method, target, body, "application/json", 10, token);
  };
  using P = std::pair<int, std::string>;
  EXPECT_EQ(http_request(d.url(), "GET", "/healthz").status, 200);  // probes need no token
  EXPECT_EQ(refusal(as("", "GET", "/v1/sessions")), (P{401, "Authorization"}));
  EXPECT_EQ(refusal(as("not-a-token-0123456789", "POST", "/v1/sessions", "{}")),
            (P{401, "Authorization"}));
  EXPECT_EQ(as("", "GET", "/v1/sessions").header("WWW-Authenticate"), "Bearer");
  auto r = as(alice, "POST", "/v1/sessions", R"({"fps":10,"detector":{"cols":32,"rows":32}})");
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string id = json::parse(r.body)["id"];
  EXPECT_EQ(as(alice, "GET", "/v1/sessions/" + id).status, 200);
  EXPECT_EQ(refusal(as(bob, "GET", "/v1/sessions/" + id)),
            (P{404, "id"}));  // not even its existence
  EXPECT_EQ(refusal(as(bob, "PATCH", "/v1/sessions/" + id, R"({"fps":5})")), (P{404, "id"}));
  EXPECT_EQ(refusal(as(bob, "DELETE", "/v1/sessions/" + id)), (P{404, "id"}));
  EXPECT_EQ(json::parse(as(bob, "GET", "/v1/sessions").body)["sessions"].size(), 0u);
  EXPECT_EQ(json::parse(as(alice, "GET", "/v1/sessions").body)["sessions"].size(), 1u);
  EXPECT_EQ(as(op, "GET", "/v1/sessions/" + id).status, 200);  // the operator sees every session
  EXPECT_EQ(refusal(as(alice, "POST", "/v1/volumes", R"({"path":"x.nii"})")).first, 403);
  EXPECT_EQ(refusal(as(alice, "DELETE", "/v1/volumes/phantom")).first, 403);
  EXPECT_EQ(refusal(as(op, "POST", "/v1/volumes", R"({"path":"no-such.nii"})")).first,
            404);                                                // allowed, then not found
  EXPECT_EQ(refusal(as(alice, "GET", "/v1/files")).first, 403);  // the data root's contents
  EXPECT_EQ(as(op, "GET", "/v1/files").status, 200);
  EXPECT_EQ(as(alice, "GET", "/metrics").status, 403);
  EXPECT_EQ(as(op, "GET", "/metrics").status, 200);
  // A route spelt another way ("//metrics" splits as "/metrics" does) asks the same token and
  // role: such spellings once passed for the page's files, open to all, and reached the route.
  for (const char* t : {"//metrics", "/metrics/", "//v1/sessions", "//v1/files", "/v1//volumes"})
    EXPECT_EQ(refusal(as("", "GET", t)), (P{401, "Authorization"})) << t;
  EXPECT_EQ(as(alice, "GET", "//metrics").status, 403);
  // Streams: the token in the header (the C++ client) or the query (browsers), and only the
  // owner's.
  Collector c;
  c.keep_payloads = false;
  SessionClient::Options o;
  o.token = alice;
  SessionClient mine(d.url(), small_spec(32, 10), c.handlers(), o);
  EXPECT_TRUE(c.wait([&] { return c.frames.size() >= 2; }));
  auto handshake = [&](const std::string& target) {
    return status_of(raw_http(
        d,
        "GET " + target +
            " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n"
            "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
        1000ms));
  };
  EXPECT_EQ(handshake("/v1/sessions/" + id + "/ws?token=" + alice), 101);
  EXPECT_EQ(handshake("/v1/sessions/" + id + "/ws?token=" + bob), 404);
  EXPECT_EQ(handshake("/v1/sessions/" + id + "/ws"), 401);
  EXPECT_EQ(status_of(raw_http(d,
                               "GET /v1/sessions/" + id + "/mjpeg?token=" + bob +
                                   " HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
                               1000ms)),
            404);
  EXPECT_EQ(status_of(raw_http(d,
                               "GET /v1/sessions/" + id + "/mjpeg?token=" + alice +
                                   " HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
                               1000ms)),
            200);
}

// ---- Origin and Host ----
TEST(Hostile, OtherPagesAndOtherHostNamesCannotDriveTheServer) {
  Daemon d({});
  const std::string host = "127.0.0.1:" + d.url().substr(d.url().rfind(':') + 1),
                    self = "http://" + host;
  const std::string body = R"({"fps":5,"detector":{"cols":32,"rows":32}})";
  auto with = [&](const std::string& headers) {
    return status_of(raw_http(d, post_raw("/v1/sessions", body, headers, host)));
  };
  EXPECT_EQ(with("Origin: http://evil.example\r\n"), 403);  // a cross-site form POST or fetch
  EXPECT_EQ(with("Origin: null\r\n"), 403);                 // a sandboxed frame
  EXPECT_EQ(with("Origin: " + self + "\r\n"), 201);         // the page fluorod serves
  EXPECT_EQ(with(""), 201);                                 // curl, the C++ client
  // DNS rebinding: another name that resolves to this machine.
  EXPECT_EQ(
      status_of(raw_http(
          d, "GET /v1/sessions HTTP/1.1\r\nHost: evil.example:80\r\nConnection: close\r\n\r\n")),
      403);
  const std::string id = create_session(d.url(), body);
  const std::string upgrade = "GET /v1/sessions/" + id + "/ws HTTP/1.1\r\nHost: " + host +
                              "\r\nConnection: Upgrade\r\n"
                              "Upgrade: websocket\r\nSec-WebSocket-Version: "
                              "13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n";
  EXPECT_EQ(status_of(raw_http(d, upgrade + "Origin: http://evil.example\r\n\r\n", 1000ms)),
            403);  // new WebSocket() elsewhere
  EXPECT_EQ(status_of(raw_http(d, upgrade + "Origin: " + self + "\r\n\r\n", 1000ms)), 101);
}

// ---- Descriptor count ----
int open_fds(pid_t pid) {
  int n = 0;
  for ([[maybe_unused]] const auto& e :
       fs::directory_iterator("/proc/" + std::to_string(pid) + "/fd"))
    ++n;
  return n;
}

// ---- TLS ----
TEST(Hostile, TlsServesHttpsAndWssOnOnePortToCurlAndTheCppClient) {
  const fs::path dir = scratch("tls");
  const std::string cert = (dir / "cert.pem").string(), key = (dir / "key.pem").string();
  const std::string make =
      "openssl req -x509 -newkey rsa:2048 -nodes -days 1 -subj /CN=127.0.0.1 "
      "-addext subjectAltName=IP:127.0.0.1 -keyout " +
      key + " -out " + cert + " 2> /dev/null";
  ASSERT_EQ(std::system(make.c_str()), 0) << "openssl could not make a test certificate";
  Daemon d({"--tls-cert", cert, "--tls-key", key});
  const std::string https = "https://" + d.url().substr(7);
  // curl: trusts the test's certificate when told to, refuses it otherwise.
  const std::string curl = "curl -sS --max-time 10 --cacert " + cert + " " + https + "/healthz";
  std::FILE* out = ::popen(curl.c_str(), "r");
  std::string got;
  for (char b[512]; std::fgets(b, sizeof b, out);) got += b;
  EXPECT_EQ(::pclose(out), 0);
  EXPECT_NE(got.find("\"status\":\"ok\""), std::string::npos) << got;
  EXPECT_NE(std::system(("curl -s --max-time 10 " + https + "/healthz > /dev/null").c_str()), 0)
      << "an unknown CA was trusted";
  // Plain HTTP on the TLS port gets no answer: nothing travels in clear.
  EXPECT_THROW(http_request(d.url(), "GET", "/healthz", "", "application/json", 3),
               std::runtime_error);
  // The C++ client: REST and the session's WebSocket over TLS.
  ::setenv("FLUORO_CA_FILE", cert.c_str(), 1);
  EXPECT_EQ(http_request(https, "GET", "/healthz").status, 200);
  {
    Collector c;
    c.keep_payloads = false;
    SessionClient s(https, small_spec(32, 10), c.handlers());
    EXPECT_TRUE(c.wait([&] { return c.frames.size() >= 3; })) << "no frames over WSS";
    protocol::Pose pose;
    pose.primary_deg = 20.0;
    const std::uint64_t seq = s.send(pose);
    EXPECT_TRUE(c.wait([&] {
      return std::any_of(c.events.begin(), c.events.end(),
                         [&](auto& e) { return e.type == "ack" && e.seq == seq; });
    }));
    s.remove();
  }
  ::unsetenv("FLUORO_CA_FILE");
  EXPECT_THROW(http_request(https, "GET", "/healthz"), std::runtime_error)
      << "the client trusted an unknown CA";
  EXPECT_TRUE(::kill(d.pid(), 0) == 0);
}

// ---- Hostile clients ----
TEST(Hostile, HostileClientsDoNotStarveAGoodSession) {
  Daemon d(
      {"--header-timeout-s", "1", "--max-connections-per-ip", "1200", "--max-connections", "1300"});
  Collector good;
  good.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), good.handlers());
  ASSERT_TRUE(good.wait([&] { return good.frames.size() >= 3; }));
  std::this_thread::sleep_for(500ms);
  const long rss0 = d.rss_kib();
  const int fd0 = open_fds(d.pid());
  const double t0 = protocol::steady_seconds();
  boost::asio::io_context ioc;

  // Slowloris: 50 connections that never finish their header are cut off after 1 s.
  std::vector<std::unique_ptr<beast::tcp_stream>> slow;
  for (int k = 0; k < 50; ++k) {
    slow.push_back(std::make_unique<beast::tcp_stream>(ioc));
    connect(*slow.back(), d);
    boost::asio::write(
        slow.back()->socket(),
        boost::asio::buffer(std::string("GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-A: ")));
  }
  // 1000 WebSockets on one session: --max-session-connections (8) take frames, the rest are
  // told "busy" and closed.
  const std::string victim =
      create_session(d.url(), R"({"fps":10,"detector":{"cols":32,"rows":32}})");
  std::vector<std::unique_ptr<RawWebSocket>> crowd;
  int upgraded = 0;
  for (int k = 0; k < 1000; ++k) {
    auto ws = std::make_unique<RawWebSocket>(ioc);
    beast::error_code ec;
    beast::get_lowest_layer(*ws).connect(
        boost::asio::ip::tcp::endpoint(
            boost::asio::ip::make_address("127.0.0.1"),
            std::uint16_t(std::stoi(d.url().substr(d.url().rfind(':') + 1)))),
        ec);
    if (!ec) ws->handshake("127.0.0.1", "/v1/sessions/" + victim + "/ws", ec);
    upgraded += !ec;
    crowd.push_back(std::move(ws));
  }
  const int connections = get_json(d.url(), "/v1/sessions/" + victim)["connections"];
  // A flood of injections on one session: bounded work, bounded echoes.
  Collector flood;
  flood.keep_payloads = false;
  SessionClient f(d.url(), small_spec(32, 5), flood.handlers());
  for (int k = 0; k < 1000; ++k) f.send(injection(3, 4, 2));
  // An unread WebSocket fed with messages whose errors echo 60 KB each, then half-closed.
  const std::string deaf = create_session(d.url(), R"({"fps":5,"detector":{"cols":32,"rows":32}})");
  auto unread = raw_websocket(ioc, d, deaf);
  const std::string echo = R"({"type":"pose","seq":1,"x":")" + std::string(60000, 'a');
  for (int k = 0; k < 300; ++k) unread->write(boost::asio::buffer(echo));
  beast::get_lowest_layer(*unread).socket().shutdown(boost::asio::ip::tcp::socket::shutdown_send);
  std::this_thread::sleep_for(1500ms);
  const double t1 = protocol::steady_seconds();

  int cut_off = 0;
  for (auto& c : slow) {
    std::array<char, 256> b{};
    beast::error_code ec;
    c->socket().non_blocking(true);
    c->socket().read_some(boost::asio::buffer(b), ec);
    cut_off += ec == boost::asio::error::eof || ec == boost::asio::error::connection_reset ||
               (!ec && b[9] == '4');
  }
  const long rss1 = d.rss_kib();
  const json fl = get_json(d.url(), "/v1/sessions/" + f.session_id());
  double fps;
  {
    std::lock_guard lock(good.mutex);
    fps = fps_of(good.frames, t0, t1);
  }
  std::printf(
      "hostile clients over %.1f s: slowloris %d/50 cut off; %d of 1000 WebSockets upgraded, %d "
      "kept by the "
      "session; flood: %zu injections kept; good session %.1f fps (20 requested); RSS %+ld KiB; "
      "fds %d -> ",
      t1 - t0, cut_off, upgraded, connections, fl["injections"].size(), fps, rss1 - rss0, fd0);
  EXPECT_EQ(cut_off, 50);
  EXPECT_LE(connections, 8);
  EXPECT_LE(fl["injections"].size(), 64u);
  // Not starved: most of its rate (half under a sanitized daemon, which the 1000 sockets slow
  // down for everyone).
  EXPECT_GE(fps, (std::getenv("FLUOROD") ? 0.5 : 0.75) * 20);
  EXPECT_TRUE(alive(d));
  if (rss_bounds()) {
    EXPECT_LT(rss1 - rss0, 256 * 1024) << "KiB";
  }
  slow.clear();
  crowd.clear();
  unread.reset();
  f.close();
  int fd1 = 0;
  for (int k = 0; k < 50; ++k) {
    std::this_thread::sleep_for(100ms);
    if ((fd1 = open_fds(d.pid())) <= fd0 + 1) break;
  }
  std::printf("%d\n", fd1);
  EXPECT_LE(fd1, fd0 + 1) << "file descriptors were left open";
}

}  // namespace
}  // namespace fluoro::test
