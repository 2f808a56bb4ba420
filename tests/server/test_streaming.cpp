// Frames end to end: rates, formats, pose changes, the pedal, slow and vanishing clients,
// shutdown, MJPEG, and the client programs.
#include <atomic>
#include <cstring>
#include <thread>
#include "support/daemon.h"

namespace fluoro::test {
namespace {

TEST(Server, FramesArriveAtTheRequestedRate) {
  Daemon d({});
  for (double fps : {10.0, 25.0}) {
    Collector c;
    c.keep_payloads = false;
    SessionClient s(d.url(), small_spec(96, fps), c.handlers());
    ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
    const double t0 = protocol::steady_seconds();
    std::this_thread::sleep_for(3s);
    const double measured = [&] {
      std::lock_guard lock(c.mutex);
      return fps_of(c.frames, t0, t0 + 3.0);
    }();
    std::printf("requested %.0f fps, delivered %.2f fps\n", fps, measured);
    EXPECT_NEAR(measured, fps, 0.12 * fps);
    std::lock_guard lock(c.mutex);
    const auto& f = c.frames.back();
    EXPECT_EQ(f.header.width, 96u);
    EXPECT_EQ(f.header.height, 96u);
    EXPECT_EQ(f.header.format, protocol::PixelFormat::jpeg);
    for (std::size_t k = 1; k < c.frames.size(); ++k)
      EXPECT_GT(c.frames[k].header.frame, c.frames[k - 1].header.frame);
  }
}

// Issue 14's lock-in: poses a little slower than the frame rate (every 55 ms to a 20 fps
// session) left some ticks without a new pose; those were rendered at full quality (5-10x the
// cost at 512^2 on llvmpipe), the session fell behind, and it could stay there (11.4 fps
// delivered of 20 in one run). Still now means three periods without a move: while the poses
// come, no frame is rendered at full quality, and the rate holds.
TEST(Server, PosesJustBelowTheFrameRateKeepTheCheaperLevelsAndTheRate) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(512, 20);
  spec.adaptive = true;
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }, 30s));
  // Warm up the levels' measured times with a short sweep, then measure.
  auto sweep = [&](double seconds, double from_deg) {
    protocol::Pose p;
    const int n = int(seconds / 0.055);
    for (int k = 0; k < n; ++k) {
      p.primary_deg = from_deg + 0.5 * k;
      s.send(p);
      std::this_thread::sleep_for(55ms);
    }
  };
  sweep(2.0, -40);
  const std::string path = "/v1/sessions/" + s.session_id();
  const json before = get_json(d.url(), path);
  const double t0 = protocol::steady_seconds();
  sweep(6.0, -20);
  const double t1 = protocol::steady_seconds();
  const json after = get_json(d.url(), path);
  const double fps = [&] {
    std::lock_guard lock(c.mutex);
    return fps_of(c.frames, t0, t1);
  }();
  const auto still =
      after["frames_still"].get<std::uint64_t>() - before["frames_still"].get<std::uint64_t>();
  const auto rendered = after["frames_rendered"].get<std::uint64_t>() -
                        before["frames_rendered"].get<std::uint64_t>();
  std::printf(
      "poses every 55 ms to a 20 fps 512^2 session: %.1f fps delivered, %llu of %llu "
      "frames taken for still\n",
      fps, static_cast<unsigned long long>(still), static_cast<unsigned long long>(rendered));
  // A pose that reaches the server over 150 ms after the one before (a stalled client thread on
  // a loaded machine) makes one still frame; two are allowed.
  EXPECT_LE(still, 2u);
  EXPECT_GE(fps, (std::getenv("FLUOROD") ? 0.5 : 0.8) * 20);
}

// A full-quality frame while another session streams goes in bands of rows, each a short job
// between the other session's frames (issue 14), and still arrives whole; the moving session
// keeps streaming meanwhile.
TEST(Server, AStillFrameBesideAMovingSessionIsRenderedInBands) {
  Daemon d({});
  Collector ca, cb;
  ca.keep_payloads = false;
  SessionSpec spec = small_spec(256, 30);
  spec.adaptive = true;
  SessionClient a(d.url(), spec, ca.handlers());
  ASSERT_TRUE(ca.wait([&] { return ca.frames.size() >= 3; }, 30s));
  auto banded = [&] {
    const std::string text = http_request(d.url(), "GET", "/metrics").body;
    const auto at = text.find("\nfluoro_frames_banded_total ");
    return at == std::string::npos ? -1.0 : std::stod(text.substr(at + 28));
  };
  EXPECT_EQ(banded(), 0.0) << "alone, a session renders its frames whole";
  std::atomic<bool> sweeping{true};
  std::thread sweep([&] {
    protocol::Pose p;
    for (int k = 0; sweeping; ++k) {
      p.primary_deg = -30 + 0.5 * (k % 120);
      a.send(p);
      std::this_thread::sleep_for(20ms);
    }
  });
  std::this_thread::sleep_for(1s);  // a's levels measured, its rate claimed
  const std::size_t a_before = [&] {
    std::lock_guard lock(ca.mutex);
    return ca.frames.size();
  }();
  SessionClient b(d.url(), small_spec(256, 30, protocol::PixelFormat::float32), cb.handlers());
  const bool arrived = cb.wait([&] { return !cb.frames.empty(); }, 30s);
  const double bands = banded();
  sweeping = false;
  sweep.join();
  ASSERT_TRUE(arrived);
  const std::size_t a_after = [&] {
    std::lock_guard lock(ca.mutex);
    return ca.frames.size();
  }();
  std::printf("b's still first frame: %.0f banded frame(s); a got %zu frames meanwhile\n", bands,
              a_after - a_before);
  EXPECT_GE(bands, 1.0);
  EXPECT_GT(a_after, a_before);
  std::lock_guard lock(cb.mutex);
  const auto& f = cb.frames.front();
  // Its render time is the render thread's time on its bands, not the span with a's frames.
  std::printf("b's first frame: render_us %u\n", f.header.render_us);
  EXPECT_GT(f.header.render_us, 0u);
  ASSERT_EQ(f.payload.size(), std::size_t(256 * 256 * 4));
  // Whole: no row left empty (every row of the phantom's frame sees some attenuation).
  for (int j = 0; j < 256; ++j) {
    float row_max = 0;
    for (int i = 0; i < 256; ++i) {
      float v;
      std::memcpy(&v, f.payload.data() + 4 * (std::size_t(j) * 256 + i), 4);
      row_max = std::max(row_max, v);
    }
    EXPECT_GT(row_max, 0.0f) << "row " << j;
  }
}

TEST(Server, EveryPixelFormatArrivesAsDocumented) {
  Daemon d({});
  Collector c;
  SessionClient s(d.url(), small_spec(48, 20, protocol::PixelFormat::jpeg), c.handlers());
  ASSERT_TRUE(c.wait([&] { return !c.frames.empty(); }));
  using protocol::PixelFormat;
  for (PixelFormat f :
       {PixelFormat::png16, PixelFormat::raw16, PixelFormat::float32, PixelFormat::jpeg}) {
    const std::uint64_t seq = s.send(protocol::Format{f});
    ASSERT_TRUE(
        c.wait([&] { return !c.frames.empty() && c.frames.back().header.last_seq >= seq; }));
    std::lock_guard lock(c.mutex);
    const auto& fr = c.frames.back();
    EXPECT_EQ(fr.header.format, f);
    EXPECT_EQ(fr.header.payload_bytes, fr.payload.size());
    const auto& p = fr.payload;
    switch (f) {
      case PixelFormat::jpeg:
        EXPECT_TRUE(p.size() > 3 && p[0] == 0xFF && p[1] == 0xD8);
        break;
      case PixelFormat::png16:
        EXPECT_TRUE(p.size() > 8 && p[1] == 'P' && p[2] == 'N' && p[3] == 'G');
        break;
      case PixelFormat::raw16:
        EXPECT_EQ(p.size(), 48u * 48 * 2);
        break;
      case PixelFormat::float32: {
        ASSERT_EQ(p.size(), 48u * 48 * 4);
        const auto v = floats(p);
        EXPECT_GT(*std::max_element(v.begin(), v.end()),
                  1.0f);  // through the body: p = integral of mu
        EXPECT_GE(*std::min_element(v.begin(), v.end()), 0.0f);
        break;
      }
      case PixelFormat::h264:  // not in this list: tests/server/test_video.cpp
        ADD_FAILURE() << "h264 is tested in test_video.cpp";
        break;
    }
  }
}

TEST(Server, APoseChangeIsReflectedWithinTwoFramesAndMatchesAOneShotRender) {
  Daemon d({});
  Collector c;
  SessionSpec spec = small_spec(64, 15, protocol::PixelFormat::float32);
  spec.adaptive = false;  // the same settings as the one-shot render, so images compare exactly
  SessionClient s(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  std::size_t before;
  std::vector<float> old_image;
  {
    std::lock_guard lock(c.mutex);
    before = c.frames.size();
    old_image = floats(c.frames.back().payload);
  }
  protocol::Pose pose;
  pose.primary_deg = 35;
  pose.secondary_deg = -20;
  const std::uint64_t seq = s.send(pose);
  ASSERT_TRUE(c.wait([&] { return !c.frames.empty() && c.frames.back().header.last_seq >= seq; }));
  std::lock_guard lock(c.mutex);
  int stale = 0;
  for (std::size_t k = before; k < c.frames.size(); ++k) stale += c.frames[k].header.last_seq < seq;
  EXPECT_LE(stale, 2) << "frames after the pose change that did not reflect it";
  const auto& f = c.frames.back();
  ASSERT_TRUE(f.latency_ms.has_value());
  std::printf("pose-to-frame latency %.1f ms, %d stale frame(s)\n", *f.latency_ms, stale);

  // The same pose as a one-shot render: the frame holds exactly that image and projection.
  const auto r = http_request(
      d.url(), "POST", "/v1/render",
      R"({"format":"float32","detector":{"cols":64,"rows":64},"pose":{"primary_deg":35,"secondary_deg":-20}})");
  ASSERT_EQ(r.status, 200) << r.body;
  std::vector<std::uint8_t> bytes(r.body.begin(), r.body.end());
  const auto ref = floats(bytes);
  const auto got = floats(f.payload);
  ASSERT_EQ(ref.size(), got.size());
  double max_diff = 0, changed = 0;
  for (std::size_t k = 0; k < ref.size(); ++k) {
    max_diff = std::max(max_diff, double(std::abs(ref[k] - got[k])));
    changed += std::abs(got[k] - old_image[k]);
  }
  EXPECT_LT(max_diff, 1e-6);
  EXPECT_GT(changed / double(ref.size()), 1e-2) << "the image did not change with the pose";
  // The header's projection is the one-shot render's (X-Fluoro-Projection).
  std::stringstream list(r.header("X-Fluoro-Projection"));
  std::string item;
  for (int k = 0; k < 12; ++k) {
    ASSERT_TRUE(std::getline(list, item, ','));
    EXPECT_NEAR(f.header.projection[k], std::stod(item), 1e-9 * (1 + std::abs(std::stod(item))));
  }
  EXPECT_TRUE(std::any_of(c.events.begin(), c.events.end(),
                          [&](auto& e) { return e.type == "ack" && e.seq == seq; }));
}

TEST(Server, PedalGatesTheStream) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(64, 20);
  spec.stream = protocol::StreamMode::pedal;
  spec.pedal = false;
  SessionClient s(d.url(), spec, c.handlers());
  std::this_thread::sleep_for(600ms);
  EXPECT_EQ(c.frame_count(), 0u) << "frames while the pedal is up";
  s.send(protocol::Pedal{true});
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 10; }));
  const std::uint64_t off = s.send(protocol::Pedal{false});
  ASSERT_TRUE(c.wait([&] {
    for (const auto& e : c.events)
      if (e.seq == off) return true;
    return false;
  }));
  std::this_thread::sleep_for(300ms);  // frames rendered before the release may still arrive
  const std::size_t n = c.frame_count();
  std::this_thread::sleep_for(800ms);
  EXPECT_EQ(c.frame_count(), n) << "frames after the pedal was released";
  const json st = get_json(d.url(), "/v1/sessions/" + s.session_id());
  EXPECT_GT(st["fluoro_time_s"].get<double>(), 0.3);
  // The dose readout: one modelled pulse per tick under the pedal, rendered or not (80 kVp,
  // 10 mA x 8 ms; renderer/detector.h).
  const TubeSettings tube{80, 2.5, 0.1, 1.0};
  const DoseRate per_pulse = dose_per_frame(Spectrum::tube(tube), tube, Exposure{}, 1100, 750,
                                            (300.0 / 64) * (300.0 / 64), 300.0 * 300.0);
  const double pulses = st["pulses"].get<double>(), frames = st["frames_rendered"].get<double>();
  std::printf(
      "%.0f pulses, %.0f frames under the pedal: reference air kerma %.3f mGy, DAP %.4f "
      "Gy cm^2\n",
      pulses, frames, st["air_kerma_mgy"].get<double>(), st["dap_gy_cm2"].get<double>());
  EXPECT_GE(pulses, frames);
  EXPECT_NEAR(st["air_kerma_mgy"].get<double>(), pulses * per_pulse.kerma_irp_ugy / 1000,
              1e-9 * pulses);
  EXPECT_NEAR(st["dap_gy_cm2"].get<double>(), pulses * per_pulse.dap_ugy_cm2 / 1e6, 1e-9 * pulses);
  EXPECT_GT(st["air_kerma_mgy"].get<double>(), 0.0);
}

// Fluoroscopy time is beam-on time in every stream mode: a continuous session counts it from
// its start (it read 0 before: only pedal time counted), over the same time as its pulses, and
// a PATCH to pedal mode with the pedal up stops it.
TEST(Server, FluoroscopyTimeIsBeamOnTimeInContinuousMode) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  const SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
  SessionClient s(d.url(), spec, c.handlers());
  const auto t0 = std::chrono::steady_clock::now();
  std::this_thread::sleep_for(1500ms);
  const json on = get_json(d.url(), "/v1/sessions/" + s.session_id());
  const double waited =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double fluoro = on["fluoro_time_s"].get<double>();
  std::printf("continuous: %.2f s of fluoroscopy time in %.2f s, %.0f pulses at 20 fps\n", fluoro,
              waited, on["pulses"].get<double>());
  EXPECT_GT(fluoro, 1.2);
  EXPECT_LT(fluoro, waited + 0.5);  // the session was made just before t0
  EXPECT_NEAR(on["pulses"].get<double>(), 20 * fluoro, 3 + 0.1 * 20 * fluoro);
  const auto patched = http_request(d.url(), "PATCH", "/v1/sessions/" + s.session_id(),
                                    R"({"stream":"pedal","pedal":false})");
  ASSERT_EQ(patched.status, 200) << patched.body;
  const double stopped = get_json(d.url(), "/v1/sessions/" + s.session_id())["fluoro_time_s"];
  std::this_thread::sleep_for(500ms);
  EXPECT_NEAR(get_json(d.url(), "/v1/sessions/" + s.session_id())["fluoro_time_s"].get<double>(),
              stopped, 1e-9)
      << "the pedal is up: no beam";
}

// The tube pulses on the session's clock, not at the render rate (issue 15, item 3): a 30 fps
// session whose frames take longer than a period to render still counts 30 pulses a second of
// pedal. A 512x512 float32 frame of the phantom takes ~100 ms on llvmpipe, so there the rendered
// frames fall well short of the pulses; on a fast GPU the two agree, and the test holds either way.
TEST(Server, DoseCountsThePulsesOfTheClockNotTheFramesRendered) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(512, 30, protocol::PixelFormat::float32);
  spec.adaptive = false;  // every frame at full quality: the slow case
  spec.stream = protocol::StreamMode::pedal;
  spec.pedal = false;
  SessionClient s(d.url(), spec, c.handlers());
  s.send(protocol::Pedal{true});
  std::this_thread::sleep_for(3s);
  s.send(protocol::Pedal{false});
  std::this_thread::sleep_for(500ms);
  const json st = get_json(d.url(), "/v1/sessions/" + s.session_id());
  const double pulses = st["pulses"].get<double>(), frames = st["frames_rendered"].get<double>();
  const double on_s = st["fluoro_time_s"].get<double>();
  std::printf("%.2f s of pedal at 30 fps: %.0f pulses, %.0f frames rendered, %.0f ticks skipped\n",
              on_s, pulses, frames, st["ticks_skipped"].get<double>());
  EXPECT_NEAR(pulses, 30 * on_s, 2 + 0.05 * 30 * on_s);
  EXPECT_LE(frames, pulses);
}

TEST(Server, AClientThatStopsReadingCostsOnlyItsOwnFrames) {
  Daemon d({});
  // A session streaming 1 MiB frames to a client that never reads them.
  const std::string id = create_session(
      d.url(), R"({"format":"float32","fps":30,"detector":{"cols":512,"rows":512}})");
  boost::asio::io_context ioc;
  const auto stalled = raw_websocket(ioc, d, id);

  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 2; }));
  const long rss0 = d.rss_kib();
  const double t0 = protocol::steady_seconds();
  std::this_thread::sleep_for(4s);
  const double t1 = protocol::steady_seconds();
  const long rss1 = d.rss_kib();
  const json st = get_json(d.url(), "/v1/sessions/" + id);
  std::printf("stalled client: %lld frames dropped of %lld rendered; server RSS %+ld KiB\n",
              st["frames_dropped"].get<long long>(), st["frames_rendered"].get<long long>(),
              rss1 - rss0);
  EXPECT_GT(st["frames_dropped"].get<double>(), 10.0);
  EXPECT_GT(metric(d.url(), "fluoro_frames_dropped_total"), 10.0);
  if (rss_bounds()) {
    EXPECT_LT(rss1 - rss0, 64 * 1024) << "server memory grew with the unread frames";
  }
  std::lock_guard lock(c.mutex);
  const double fps = fps_of(c.frames, t0, t1);
  std::printf("the other session: %.1f fps (20 requested)\n", fps);
  EXPECT_NEAR(fps, 20.0, 3.0);
}

TEST(Server, AnAbruptDisconnectMidFrameLeavesNoSessionBehind) {
  Daemon d({"--session-idle-s", "1.5"});
  const std::string id =
      create_session(d.url(), R"({"format":"float32","detector":{"cols":256,"rows":256}})");
  {
    boost::asio::io_context ioc;
    const auto ws = raw_websocket(ioc, d, id);
    // Read a little of the first frame (256 KiB) off the raw socket, then reset the connection.
    auto& sock = beast::get_lowest_layer(*ws).socket();
    std::array<char, 4096> part{};
    std::size_t got = 0;
    while (got < 20000) got += sock.read_some(boost::asio::buffer(part));
    linger lg{1, 0};  // RST, not FIN
    ::setsockopt(sock.native_handle(), SOL_SOCKET, SO_LINGER, &lg, sizeof lg);
    sock.close();
  }
  bool dropped_connection = false;
  for (int i = 0; i < 50 && !dropped_connection; ++i) {
    std::this_thread::sleep_for(50ms);
    dropped_connection = get_json(d.url(), "/v1/sessions/" + id)["connections"] == 0;
  }
  EXPECT_TRUE(dropped_connection);
  // With no connection the session ends after --session-idle-s.
  int status = 200;
  for (int i = 0; i < 60 && status == 200; ++i) {
    std::this_thread::sleep_for(100ms);
    status = http_request(d.url(), "GET", "/v1/sessions/" + id).status;
  }
  EXPECT_EQ(status, 404);
  EXPECT_EQ(metric(d.url(), "fluoro_sessions"), 0);
  EXPECT_EQ(metric(d.url(), "fluoro_connections"), 0);
}

TEST(Server, SigtermTellsTheSessionsAndExitsCleanly) {
  Daemon d({});
  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 2; }));
  EXPECT_EQ(d.stop(), 0);
  ASSERT_TRUE(c.wait([&] { return !c.closed.empty(); }, 3s));
  std::lock_guard lock(c.mutex);
  EXPECT_TRUE(std::any_of(c.events.begin(), c.events.end(), [](auto& e) {
    return e.type == "closing" && e.message.find("shutting down") != std::string::npos;
  }));
}

TEST(Server, MjpegStreamServesJpegParts) {
  Daemon d({});
  const std::string id =
      create_session(d.url(), R"({"fps":20,"detector":{"cols":128,"rows":128}})");
  boost::asio::io_context ioc;
  beast::tcp_stream stream(ioc);
  connect(stream, d);
  const std::string req = "GET /v1/sessions/" + id + "/mjpeg HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n";
  boost::asio::write(stream, boost::asio::buffer(req));
  std::string got;
  std::array<char, 65536> buf{};
  const auto until = std::chrono::steady_clock::now() + 2s;
  while (std::chrono::steady_clock::now() < until) {
    stream.expires_after(1s);
    beast::error_code ec;
    const std::size_t n = stream.read_some(boost::asio::buffer(buf), ec);
    if (ec) break;
    got.append(buf.data(), n);
  }
  EXPECT_EQ(got.rfind("HTTP/1.1 200 OK", 0), 0u);
  EXPECT_NE(got.find("multipart/x-mixed-replace; boundary=fluoroframe"), std::string::npos);
  std::size_t parts = 0, at = 0;
  while ((at = got.find("--fluoroframe\r\nContent-Type: image/jpeg", at)) != std::string::npos) {
    ++parts;
    ++at;
  }
  std::printf("%zu MJPEG parts in 2 s at 20 fps\n", parts);
  EXPECT_GE(parts, 30u);
  EXPECT_NE(got.find("\xFF\xD8\xFF"), std::string::npos);  // JPEG start of image
}

TEST(Clients, LoadTestHarnessEightSessions) {
  Daemon d({});
  const fs::path out = scratch("loadtest") / "report.json";
  const std::string cmd = std::string(LOADTEST_PATH) + " --url " + d.url() +
                          " --sessions 8 --fps 10 --duration 5 --size 128x128 --json " +
                          out.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  std::ifstream in(out);
  const json r = json::parse(in);
  ASSERT_EQ(r["per_session"].size(), 8u);
  // Every session is served, and fairly (one render job each in turn): the rate itself is the
  // machine's (4.4 fps each alone on these 2 cores, under 3 beside another test), so it is
  // reported, not asserted, beyond being alive and under the requested 10.
  double lo = 1e9, hi = 0;
  for (const auto& s : r["per_session"]) {
    EXPECT_GT(s["frames"].get<double>(), 5.0) << s.dump();
    EXPECT_TRUE(s["errors"].empty()) << s.dump();
    EXPECT_GT(s["fps"].get<double>(), 1.0) << s.dump();
    EXPECT_LE(s["fps"].get<double>(), 11.0) << s.dump();
    lo = std::min(lo, s["fps"].get<double>());
    hi = std::max(hi, s["fps"].get<double>());
    EXPECT_GT(s["latency_ms_p50"].get<double>(), 0.0) << s.dump();
    EXPECT_GT(s["bytes_per_s"].get<double>(), 0.0) << s.dump();
  }
  EXPECT_GT(lo, 0.6 * hi) << "sessions were served unevenly: " << lo << " to " << hi << " fps";
  EXPECT_TRUE(r["summary"]["ok"].get<bool>());
  EXPECT_EQ(metric(d.url(), "fluoro_sessions"), 0) << "the harness left sessions behind";
}

// h264 through the harness: every frame it got decodes (libavcodec, opened at run time; a
// frame that does not is an error in the report), warm-up frames included.
TEST(Clients, LoadTestHarnessDecodesH264) {
  Daemon d({});
  const fs::path out = scratch("loadtest") / "h264.json";
  const std::string cmd = std::string(LOADTEST_PATH) + " --url " + d.url() +
                          " --sessions 2 --fps 10 --duration 3 --size 96x96 --noise on" +
                          " --format h264 --json " + out.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  std::ifstream in(out);
  const json r = json::parse(in);
  EXPECT_EQ(r["summary"]["decoder"], "libavcodec");
  EXPECT_EQ(r["summary"]["errors"], 0);
  for (const auto& s : r["per_session"]) {
    EXPECT_GT(s["frames"].get<double>(), 5.0) << s.dump();
    EXPECT_GE(s["decoded"].get<double>(), s["frames"].get<double>()) << s.dump();
  }
}

TEST(Clients, TrainerDemoRunsItsScript) {
  Daemon d({});
  const std::string cmd =
      std::string(TRAINER_PATH) + " --url " + d.url() + " --duration 4 --size 128x128";
  EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
}

// Two nodes behind HAProxy (docker/haproxy-config.sh, the config the compose file uses too).

// A recreated session starts from every setting its client sent, beam, effects and subtraction
// included, not only the pose, detector, pedal, rate and format (issue 12); a setting the server
// refused is not among them, or every recreation would be refused too.
TEST(Clients, ARecreatedSessionKeepsTheBeamEffectsAndSubtractionItWasSent) {
  Daemon d({});
  SessionClient::Options options;
  options.recreate = true;
  Collector c;
  c.keep_payloads = false;
  SessionClient client(d.url(), small_spec(64, 10), c.handlers(), options);
  protocol::BeamSetting beam;
  beam.kvp = 70;
  protocol::Effects effects;
  effects.noise = true;
  client.send(beam);
  client.send(effects);
  client.send(protocol::SubtractionSetting{protocol::Subtraction::dsa});
  protocol::BeamSetting refused;
  refused.kvp = 500;
  const std::uint64_t last = client.send(refused);
  ASSERT_TRUE(c.wait_event([&](auto& e) { return e.type == "error" && e.seq == last; }))
      << "the 500 kVp beam was not refused";
  const std::string old_id = client.session_id();
  ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + old_id).status, 204);
  ASSERT_TRUE(c.wait_event([](auto& e) { return e.type == "recreated"; }, 15s))
      << "the client did not recreate its deleted session: " << c.closed;
  ASSERT_NE(client.session_id(), old_id);
  const json s = get_json(d.url(), "/v1/sessions/" + client.session_id());
  EXPECT_EQ(s["beam"]["kvp"], 70.0) << s.dump();
  EXPECT_EQ(s["effects"]["noise"], true) << s.dump();
  EXPECT_EQ(s["subtraction"], "dsa") << s.dump();
  EXPECT_EQ(s["detector"]["cols"], 64) << s.dump();
}

// The server answers controls in order but drops those over --max-controls-per-s unanswered: a
// newer acknowledged setting must not be undone at recreation by an older one left unanswered.
TEST(Clients, ARecreatedSessionKeepsTheNewestSettingWhenAnOlderOneWentUnanswered) {
  Daemon d({"--max-controls-per-s", "2"});
  SessionClient::Options options;
  options.recreate = true;
  Collector c;
  c.keep_payloads = false;
  SessionClient client(d.url(), small_spec(32, 5), c.handlers(), options);
  auto beam = [](double kvp) {
    protocol::BeamSetting b;
    b.kvp = kvp;
    return b;
  };
  auto answered = [&](std::uint64_t seq) {
    return c.wait_event([&](auto& e) { return e.seq == seq; });
  };
  const auto t0 = std::chrono::steady_clock::now();
  client.send(beam(70));
  client.send(beam(75));
  const std::uint64_t dropped = client.send(beam(80));  // the third in the second: dropped
  ASSERT_TRUE(c.wait_event([](auto& e) { return e.type == "error" && e.code == "busy" && !e.seq; }))
      << "the rate limit did not speak";
  std::this_thread::sleep_until(t0 + 1200ms);
  const std::uint64_t newest = client.send(beam(90));
  ASSERT_TRUE(answered(newest));
  EXPECT_FALSE(
      std::any_of(c.events.begin(), c.events.end(), [&](auto& e) { return e.seq == dropped; }));
  EXPECT_EQ(get_json(d.url(), "/v1/sessions/" + client.session_id())["beam"]["kvp"], 90.0);
  const std::string old_id = client.session_id();
  ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + old_id).status, 204);
  ASSERT_TRUE(c.wait_event([](auto& e) { return e.type == "recreated"; }, 15s)) << c.closed;
  EXPECT_EQ(get_json(d.url(), "/v1/sessions/" + client.session_id())["beam"]["kvp"], 90.0)
      << "an older unanswered setting undid the newest";
}

}  // namespace
}  // namespace fluoro::test
