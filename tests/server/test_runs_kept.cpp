// Recorded runs on disk (fluorod --state-dir, session/run_store.h) from a real fluorod: a run
// spools its frames to a file while it records, is kept as a DICOM file a second or two after
// it ends (its session going on) or when its session ends, and outlives the process byte for
// byte, a SIGKILL included; the budget is the disk's, the oldest ended run going
// first; the folder's hostile contents (links, leftovers) are never followed or served; and a
// full disk (a tmpfs of 1 MiB in a mount namespace of fluorod's own) ends the run, not the stream.
#include <unistd.h>

#include "support/daemon.h"

namespace fluoro::test {
namespace {

using P = std::pair<int, std::string>;

// Waits for the session's PATCH to take and then for `n` more frames.
void patch_and_wait(const Daemon& d, const std::string& id, Collector& c, const std::string& body,
                    std::size_t n) {
  ASSERT_EQ(http_request(d.url(), "PATCH", "/v1/sessions/" + id, body).status, 200);
  const std::size_t at = c.frame_count();
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= at + n; })) << "no frames after " << body;
}

json runs(const Daemon& d, const std::string& id) {
  return get_json(d.url(), "/v1/sessions/" + id + "/runs");
}

// GET target until it is not 503 (a run being written as its session ends): its answer.
protocol::HttpReply kept(const Daemon& d, const std::string& target) {
  for (int k = 0;; ++k) {
    auto r = http_request(d.url(), "GET", target);
    if (r.status != 503 || k == 200) return r;
    std::this_thread::sleep_for(50ms);
  }
}

// The session's first run, once it has one.
json first_run(const Daemon& d, const std::string& id) {
  const json list = runs(d, id);
  return list["runs"].empty() ? json::object() : list["runs"][0];
}

std::vector<std::string> files_in(const fs::path& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) out.push_back(e.path().filename().string());
  std::sort(out.begin(), out.end());
  return out;
}

// Two runs of a session (record on, off, on again) spool their frames, the first kept as its
// file while the second records, and both as the files they download as; a session the shutdown
// ended keeps its run too. After a restart every one is there, the same bytes, and what was planted
// meanwhile (a spool a killed node left, a link named as a run to another file, a folder that is a
// link) is removed or never followed.
TEST(RunsKept, AStateDirKeepsEveryFinishedRunAcrossARestartByteForByte) {
  const fs::path dir = scratch("runs-kept") / "state";
  const fs::path secret = scratch("runs-kept-secret") / "secret.dcm";
  std::ofstream(secret) << "SECRET: not a run of this server";
  std::string first, shut, run1;
  {
    Daemon d({"--state-dir", dir.string()});
    Collector c;
    c.keep_payloads = false;
    SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
    spec.record = true;
    SessionClient s(d.url(), spec, c.handlers());
    first = s.session_id();
    ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 6; }));
    patch_and_wait(d, first, c, R"({"record": false})", 2);
    patch_and_wait(d, first, c, R"({"record": true})", 4);
    const json list = runs(d, first);
    ASSERT_EQ(list["runs"].size(), 2u) << list;
    const int frames1 = list["runs"][0]["frames"];
    EXPECT_GE(frames1, 6);
    // While it records, the frames are in the spool, a slot each (32 x 32 x 2 bytes); the run
    // that ended is its file within two seconds (a second's grace for late frames, at the
    // server's next second).
    const fs::path folder = dir / "runs" / first;
    EXPECT_EQ(fs::file_size(folder / "2.spool") % (32 * 32 * 2), 0u);
    ASSERT_TRUE(until([&] { return fs::exists(folder / "1.dcm"); }, 5s))
        << "run 1 ended, its session going on, is not a file";
    EXPECT_EQ(files_in(folder), (std::vector<std::string>{"1.dcm", "2.spool"}));
    const json now = runs(d, first);
    ASSERT_EQ(now["runs"].size(), 2u) << now;
    EXPECT_EQ(now["runs"][0]["frames"], frames1) << "no frame of the ended run added after";
    EXPECT_EQ(now["runs"][0]["recording"], false);
    EXPECT_EQ(now["runs"][1]["recording"], true);
    EXPECT_EQ(
        now["recording_used_bytes"].get<std::int64_t>(),
        std::int64_t(fs::file_size(folder / "1.dcm")) + now["runs"][1]["bytes"].get<std::int64_t>())
        << "the budget holds the file and the spool";
    const auto live = http_request(d.url(), "GET", "/v1/sessions/" + first + "/runs/1");
    ASSERT_EQ(live.status, 200) << live.body;
    run1 = live.body;
    ASSERT_GT(run1.size(), 132u + std::size_t(frames1) * 32 * 32 * 2);
    EXPECT_EQ(run1.substr(128, 4), "DICM");
    EXPECT_EQ(run1.size(), fs::file_size(folder / "1.dcm")) << "the session's run is the file";
    EXPECT_TRUE(http_request(d.url(), "GET", "/v1/records/" + first + "/runs/1").body == run1)
        << "a live record's run is its session's";
    EXPECT_EQ(http_request(d.url(), "GET", "/v1/sessions/" + first + "/runs/2").status, 200)
        << "the run recording now downloads from its spool";
    EXPECT_EQ(get_json(d.url(), "/v1/records/" + first)["runs"][1]["dicom"],
              "/v1/records/" + first + "/runs/2");

    ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + first).status, 204);
    const auto ended = kept(d, "/v1/records/" + first + "/runs/1");
    ASSERT_EQ(ended.status, 200) << ended.body;
    EXPECT_TRUE(ended.body == run1) << "the file kept is the run as it downloaded";
    EXPECT_EQ(ended.header("Content-Disposition"),
              "attachment; filename=\"fluoro-" + first + "-run1.dcm\"");
    const auto second = kept(d, "/v1/records/" + first + "/runs/2");
    ASSERT_EQ(second.status, 200);
    EXPECT_GT(second.body.size(), 132u + 4u * 32 * 32 * 2);
    EXPECT_EQ(files_in(folder), (std::vector<std::string>{"1.dcm", "2.dcm"}));
    EXPECT_EQ(fs::file_size(folder / "1.dcm"), run1.size());
    const json record = get_json(d.url(), "/v1/records/" + first);
    for (const json& r : record["runs"]) {
      EXPECT_EQ(r["stored"], true) << r;
      EXPECT_EQ(r["dicom"],
                "/v1/records/" + first + "/runs/" + std::to_string(r["run"].get<int>()));
    }
    // A session the shutdown ends: its run is written before fluorod exits.
    Collector c2;
    c2.keep_payloads = false;
    SessionClient s2(d.url(), spec, c2.handlers());
    shut = s2.session_id();
    ASSERT_TRUE(c2.wait([&] { return c2.frames.size() >= 3; }));
    EXPECT_EQ(metric(d.url(), "fluoro_run_write_errors_total"), 0);
    EXPECT_EQ(d.stop(), 0);
  }
  EXPECT_TRUE(fs::exists(dir / "runs" / shut / "1.dcm"));
  // Planted while it was down: what a killed node leaves, and links.
  const fs::path folder = dir / "runs" / first;
  std::ofstream(folder / "3.spool") << std::string(4096, 'x');
  std::ofstream(folder / "4.dcm.tmp") << "half a file";
  std::ofstream(folder / "notes.txt") << "an operator's";
  fs::create_symlink(secret, folder / "9.dcm");
  fs::create_symlink(secret.parent_path(), dir / "runs" / "sLinked");
  fs::create_symlink(secret, secret.parent_path() / "1.dcm");

  Daemon d({"--state-dir", dir.string()});
  const auto again = http_request(d.url(), "GET", "/v1/records/" + first + "/runs/1");
  ASSERT_EQ(again.status, 200) << again.body;
  EXPECT_TRUE(again.body == run1) << "the same run, byte for byte, after the restart";
  EXPECT_EQ(http_request(d.url(), "GET", "/v1/records/" + shut + "/runs/1").body.substr(128, 4),
            "DICM");
  EXPECT_EQ(get_json(d.url(), "/v1/records/" + shut)["runs"][0]["stored"], true);
  EXPECT_FALSE(fs::exists(folder / "3.spool")) << "a killed node's spool is removed";
  EXPECT_FALSE(fs::exists(folder / "4.dcm.tmp"));
  EXPECT_TRUE(fs::exists(folder / "notes.txt")) << "what is not a run is left alone";
  for (const std::string& target :
       {"/v1/records/" + first + "/runs/9", "/v1/records/" + first + "/runs/3",
        "/v1/records/" + first + "/runs/0", "/v1/records/" + first + "/runs/abc",
        "/v1/records/" + first + "/runs/1234567", "/v1/records/" + first + "/runs/%2E%2E",
        "/v1/records/" + first + "/runs/1%2F..%2F..%2F9"}) {
    const auto r = http_request(d.url(), "GET", target);
    EXPECT_EQ(refusal(r), (P{404, "run"})) << target;
    EXPECT_EQ(r.body.find("SECRET"), std::string::npos) << "a link is never followed";
  }
  EXPECT_EQ(refusal(http_request(d.url(), "GET", "/v1/records/sLinked/runs/1")), (P{404, "id"}));
  EXPECT_EQ(refusal(http_request(d.url(), "GET", "/v1/records/no-such/runs/1")), (P{404, "id"}));
  EXPECT_NE(d.log().find("9.dcm: not a recorded run"), std::string::npos) << d.log();
  EXPECT_EQ(d.stop(), 0);
}

// A node killed (SIGKILL) while its session records: the run that ended two seconds before is
// its file, and is there after the restart byte for byte, the record's checkpoint listing it as
// stored; the run the kill cut (a spool) is gone, and its record says so.
TEST(RunsKept, ARunEndedBeforeASigkillIsKept) {
  const fs::path dir = scratch("runs-killed") / "state";
  std::string id, run1;
  int frames1 = 0;
  {
    Daemon d({"--state-dir", dir.string()}, scratch("runs-killed-1"));
    Collector c;
    c.keep_payloads = false;
    SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
    spec.record = true;
    SessionClient s(d.url(), spec, c.handlers());
    id = s.session_id();
    ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 6; }));
    patch_and_wait(d, id, c, R"({"record": false})", 2);
    const fs::path folder = dir / "runs" / id;
    ASSERT_TRUE(until([&] { return fs::exists(folder / "1.dcm"); }, 5s));
    frames1 = first_run(d, id)["frames"];
    run1 = http_request(d.url(), "GET", "/v1/sessions/" + id + "/runs/1").body;
    patch_and_wait(d, id, c, R"({"record": true})", 4);
    // The checkpoint that lists run 1 as kept and run 2 begun, then the kill.
    ASSERT_TRUE(until(
        [&] { return get_json(d.url(), "/v1/sessions/" + id + "/record")["runs"].size() == 2; }));
    std::this_thread::sleep_for(1500ms);
    ASSERT_TRUE(fs::exists(folder / "2.spool"));
    kill(d.pid(), SIGKILL);
  }
  Daemon d({"--state-dir", dir.string()}, scratch("runs-killed-2"));
  const auto again = http_request(d.url(), "GET", "/v1/records/" + id + "/runs/1");
  ASSERT_EQ(again.status, 200) << again.body;
  EXPECT_TRUE(again.body == run1) << "the run as it downloaded before the kill";
  EXPECT_GT(run1.size(), std::size_t(frames1) * 32 * 32 * 2);
  const json record = get_json(d.url(), "/v1/records/" + id);
  EXPECT_EQ(record["live"], true) << "the last checkpoint: its session never ended";
  ASSERT_EQ(record["runs"].size(), 2u) << record;
  EXPECT_EQ(record["runs"][0]["frames"], frames1);
  EXPECT_EQ(record["runs"][0]["stored"], true);
  EXPECT_EQ(record["runs"][1]["stored"], false) << "the run the kill cut";
  EXPECT_EQ(record["runs"][1]["dicom"], nullptr);
  EXPECT_FALSE(fs::exists(dir / "runs" / id / "2.spool"));
  EXPECT_EQ(refusal(http_request(d.url(), "GET", "/v1/records/" + id + "/runs/2")),
            (P{404, "run"}));
  EXPECT_EQ(d.stop(), 0);
}

// --max-recording-mib is the disk's with --state-dir: a session recording when it is spent
// removes the oldest ended session's run (its record then says so), then stops its own run at
// what the budget holds, 32 frames of 64 x 64 in 0.25 MiB.
TEST(RunsKept, TheDiskBudgetTakesTheOldestEndedRunFirst) {
  const fs::path dir = scratch("runs-budget") / "state";
  Daemon d({"--state-dir", dir.string(), "--max-recording-mib", "0.25"});
  SessionSpec spec = small_spec(64, 20, protocol::PixelFormat::raw16);
  spec.record = true;
  std::string old;
  {
    Collector c;
    c.keep_payloads = false;
    SessionClient s(d.url(), spec, c.handlers());
    old = s.session_id();
    ASSERT_TRUE(until([&] { return first_run(d, old).value("frames", 0) >= 20; }));
    ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + old).status, 204);
  }
  ASSERT_EQ(kept(d, "/v1/records/" + old + "/runs/1").status, 200);
  EXPECT_EQ(get_json(d.url(), "/v1/records/" + old)["runs"][0]["stored"], true);

  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), spec, c.handlers());
  const std::string id = s.session_id();
  json list;
  ASSERT_TRUE(until([&] {
    list = runs(d, id);
    return !list["runs"].empty() && list["runs"][0]["truncated"].get<bool>();
  })) << list;
  EXPECT_EQ(list["runs"][0]["frames"], 32) << "all the budget: 0.25 MiB / (64 x 64 x 2 bytes)";
  EXPECT_EQ(list["recording_used_bytes"], 32 * 64 * 64 * 2);
  EXPECT_EQ(list["recording_budget_bytes"], 256 * 1024);
  const json record = get_json(d.url(), "/v1/records/" + old);
  EXPECT_EQ(record["runs"][0]["stored"], false) << record["runs"];
  EXPECT_TRUE(record["runs"][0]["dicom"].is_null());
  EXPECT_EQ(refusal(http_request(d.url(), "GET", "/v1/records/" + old + "/runs/1")),
            (P{404, "run"}));
  EXPECT_FALSE(fs::exists(dir / "runs" / old)) << "its folder goes with its last run";
  EXPECT_EQ(d.stop(), 0);
}

// A full disk under --state-dir (a 1 MiB tmpfs that only fluorod sees: unshare -m) ends the run
// being recorded, with an error in /metrics and the log; the stream goes on, the run downloads
// with the frames it kept, another session streams, and the session's record is still served.
TEST(RunsKept, AFullDiskEndsTheRunNotTheStream) {
  if (::geteuid() != 0 || std::system("unshare -m true 2> /dev/null") != 0)
    GTEST_SKIP() << "a tmpfs of fluorod's own needs root and unshare(1): skipped";
  const fs::path dir = scratch("runs-full") / "state";
  fs::create_directories(dir);
  Daemon d({"--state-dir", dir.string()}, scratch("runs-full-daemon"),
           {"/usr/bin/unshare", "-m", "/bin/sh", "-c",
            "mount -t tmpfs -o size=1m tmpfs \"$0\" && exec \"$@\"", dir.string()});
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(128, 20, protocol::PixelFormat::raw16);
  spec.record = true;
  SessionClient s(d.url(), spec, c.handlers());
  const std::string id = s.session_id();
  json list;
  ASSERT_TRUE(until([&] {
    list = runs(d, id);
    return !list["runs"].empty() && list["runs"][0]["truncated"].get<bool>();
  })) << list;
  const int frames = list["runs"][0]["frames"];
  EXPECT_GT(frames, 5);
  EXPECT_LT(frames, 33) << "1 MiB holds at most 32 frames of 128 x 128 x 2 bytes";
  EXPECT_GE(metric(d.url(), "fluoro_run_write_errors_total"), 1);
  EXPECT_NE(d.log().find("No space left on device"), std::string::npos);
  const std::size_t at = c.frame_count();
  EXPECT_TRUE(c.wait([&] { return c.frames.size() >= at + 10; })) << "the stream goes on";
  const auto file = http_request(d.url(), "GET", "/v1/sessions/" + id + "/runs/1");
  ASSERT_EQ(file.status, 200) << file.body;
  EXPECT_GT(file.body.size(), std::size_t(frames) * 128 * 128 * 2);
  {
    Collector c2;
    SessionClient other(d.url(), small_spec(32, 20, protocol::PixelFormat::raw16), c2.handlers());
    EXPECT_TRUE(c2.wait([&] { return c2.frames.size() >= 3; }));
  }
  ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + id).status, 204);
  // Its file cannot be written (the spool fills the disk): the record says the run is not kept.
  const auto run = kept(d, "/v1/records/" + id + "/runs/1");
  EXPECT_EQ(refusal(run), (P{404, "run"})) << run.body;
  const json record = get_json(d.url(), "/v1/records/" + id);
  EXPECT_EQ(record["runs"][0]["stored"], false);
  EXPECT_EQ(record["runs"][0]["frames"], frames);
  EXPECT_GE(metric(d.url(), "fluoro_run_write_errors_total"), 2);
  EXPECT_EQ(d.stop(), 0);
}

}  // namespace
}  // namespace fluoro::test
