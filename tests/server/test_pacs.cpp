// Runs and dose reports to a PACS (fluorod --pacs, server/src/pacs.h): Debian's Orthanc with
// its DICOMweb plugin, started by the test on loopback, takes them by STOW-RS; the test reads
// them back by QIDO-RS and Orthanc's own files. A PACS that is down, then one that answers
// garbage, then a restart of fluorod: the queue on disk keeps every object, and once Orthanc is
// up each arrives once, byte for byte what fluorod serves, and dciodvfy finds no error in them.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <set>

#include "support/daemon.h"
#include "support/postgres.h"

namespace fluoro::test {
namespace {

constexpr const char* kDicomWebPlugin = "/usr/share/orthanc/plugins/libOrthancDicomWeb.so";

class Orthanc {
 public:
  Orthanc(const fs::path& dir, int port) : url_("http://127.0.0.1:" + std::to_string(port)) {
    fs::create_directories(dir / "db");
    const fs::path config = dir / "orthanc.json";
    std::ofstream(config) << json{{"Name", "fluoro-test"},
                                  {"StorageDirectory", (dir / "db").string()},
                                  {"IndexDirectory", (dir / "db").string()},
                                  {"HttpPort", port},
                                  {"DicomServerEnabled", false},
                                  {"RemoteAccessAllowed", false},
                                  {"AuthenticationEnabled", false},
                                  {"Plugins", {kDicomWebPlugin}},
                                  {"DicomWeb", {{"Enable", true}, {"Root", "/dicom-web/"}}}}
                                 .dump();
    pid_ = spawn({"Orthanc", config.string()}, dir / "orthanc.log");
    for (int i = 0; i < 100; ++i) {
      std::this_thread::sleep_for(100ms);
      try {
        if (http_request(url_, "GET", "/system", "", "", 1.0).status == 200) return;
      } catch (const std::exception&) {
      }
    }
    throw std::runtime_error("Orthanc did not come up");
  }
  ~Orthanc() {
    kill(pid_, SIGTERM);
    waitpid(pid_, nullptr, 0);
  }
  const std::string& url() const { return url_; }

 private:
  std::string url_;
  pid_t pid_ = -1;
};

// A "PACS" on port that answers every connection with bytes that are not HTTP, then closes.
class Garbage {
 public:
  explicit Garbage(int port) {
    fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    int one = 1;
    setsockopt(fd_, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(std::uint16_t(port));
    inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(fd_, 8) != 0)
      throw std::runtime_error("cannot listen for the garbage PACS");
    thread_ = std::thread([this] {
      for (;;) {
        const int c = ::accept(fd_, nullptr, nullptr);
        if (c < 0) return;
        ++answered;
        const char junk[] = "\x16\x03garbage, not HTTP\r\n\r\n";
        (void)::send(c, junk, sizeof junk - 1, MSG_NOSIGNAL);
        ::close(c);
      }
    });
  }
  ~Garbage() {
    ::shutdown(fd_, SHUT_RDWR);
    ::close(fd_);
    thread_.join();
  }
  std::atomic<int> answered{0};

 private:
  int fd_ = -1;
  std::thread thread_;
};

int dciodvfy_errors(const std::string& bytes, const fs::path& file) {
  std::ofstream(file, std::ios::binary) << bytes;
  const fs::path out = file.string() + ".txt";
  std::system(("dciodvfy " + file.string() + " > " + out.string() + " 2>&1").c_str());
  std::ifstream in(out);
  int errors = 0;
  for (std::string line; std::getline(in, line);) errors += line.rfind("Error", 0) == 0;
  return errors;
}

TEST(Pacs, RunsAndDoseReportsReachAPacsThatWasDownAndNothingIsLost) {
  ASSERT_EQ(std::system("command -v Orthanc > /dev/null"), 0)
      << "Orthanc is not installed (scripts/install-deps.sh --test installs orthanc)";
  ASSERT_TRUE(fs::exists(kDicomWebPlugin)) << "orthanc-dicomweb is not installed";
  ASSERT_EQ(std::system("command -v dciodvfy > /dev/null"), 0);
  const fs::path base = scratch("pacs");
  const fs::path state = base / "state";
  const int port = 40000 + ::getpid() % 20000;
  const std::vector<std::string> args = {
      "--state-dir", state.string(), "--pacs",
      "http://127.0.0.1:" + std::to_string(port) + "/dicom-web/"};
  std::string id, run, rdsr;
  {
    // The PACS down: a run and a dose report wait on disk.
    Daemon d(args, scratch("pacs-node1"));
    Collector c;
    c.keep_payloads = false;
    SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
    spec.record = true;
    {
      SessionClient s(d.url(), spec, c.handlers());
      id = s.session_id();
      ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 6; }));
      ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + id).status, 204);
    }
    ASSERT_TRUE(until(
        [&] { return http_request(d.url(), "GET", "/v1/records/" + id + "/runs/1").status == 200; },
        10s));
    run = http_request(d.url(), "GET", "/v1/records/" + id + "/runs/1").body;
    rdsr = http_request(d.url(), "GET", "/v1/records/" + id + "/rdsr").body;
    ASSERT_TRUE(until([&] { return metric(d.url(), "fluoro_pacs_errors_total") >= 1; }, 10s));
    ASSERT_TRUE(until(
        [&] {
          return metric(d.url(), "fluoro_pacs_queue_bytes") == double(run.size() + rdsr.size());
        },
        10s))
        << "both wait on disk";
    // A PACS that answers garbage: tried again, nothing lost.
    {
      Garbage junk(port);
      const double before = metric(d.url(), "fluoro_pacs_errors_total");
      EXPECT_TRUE(until([&] { return junk.answered > 0; }, 15s)) << "not tried again";
      EXPECT_TRUE(until([&] { return metric(d.url(), "fluoro_pacs_errors_total") > before; }, 5s));
    }
    EXPECT_EQ(metric(d.url(), "fluoro_pacs_sent_total"), 0);
    EXPECT_EQ(metric(d.url(), "fluoro_pacs_queue_bytes"), double(run.size() + rdsr.size()));
    EXPECT_NE(d.log().find("trying again, backing off"), std::string::npos);
    EXPECT_EQ(d.stop(), 0);
  }
  // Restarted, with the PACS up: the queue it kept goes out, each object once.
  Orthanc pacs(base / "orthanc", port);
  Daemon d(args, scratch("pacs-node2"));
  ASSERT_TRUE(until([&] { return metric(d.url(), "fluoro_pacs_sent_total") == 2; }, 20s))
      << d.log();
  EXPECT_EQ(metric(d.url(), "fluoro_pacs_queue_bytes"), 0);
  EXPECT_EQ(metric(d.url(), "fluoro_pacs_dropped_total"), 0);
  // QIDO-RS: the study holds the run and the report.
  const json record = get_json(d.url(), "/v1/records/" + id);
  const std::string study = record["dicom"]["study_uid"];
  const json found = get_json(pacs.url(), "/dicom-web/studies/" + study + "/instances");
  std::set<std::string> uids;
  for (const json& i : found) uids.insert(i["00080018"]["Value"][0].get<std::string>());
  EXPECT_EQ(uids.size(), 2u) << found.dump().substr(0, 400);
  EXPECT_TRUE(uids.count(record["dicom"]["report_sop_uid"].get<std::string>()));
  // Orthanc's files are fluorod's, byte for byte, and dciodvfy finds no error in them.
  std::set<std::string> bodies;
  for (const json& i : get_json(pacs.url(), "/instances"))
    bodies.insert(
        http_request(pacs.url(), "GET", "/instances/" + i.get<std::string>() + "/file").body);
  EXPECT_EQ(bodies.size(), 2u);
  EXPECT_TRUE(bodies.count(run)) << "the run read back is not the one fluorod serves";
  EXPECT_TRUE(bodies.count(rdsr)) << "the dose report read back is not the one fluorod serves";
  EXPECT_EQ(dciodvfy_errors(run, base / "run.dcm"), 0);
  EXPECT_EQ(dciodvfy_errors(rdsr, base / "rdsr.dcm"), 0);
  // A run kept from now on goes at once.
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
  spec.record = true;
  {
    SessionClient s(d.url(), spec, c.handlers());
    ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
    ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + s.session_id()).status, 204);
  }
  EXPECT_TRUE(until([&] { return metric(d.url(), "fluoro_pacs_sent_total") == 4; }, 15s));
  EXPECT_EQ(get_json(pacs.url(), "/instances").size(), 4u);
  EXPECT_EQ(d.stop(), 0);
}

// A node lost with its disk (SIGKILL; its --state-dir never seen again): the run it recorded
// went to the PACS a second after its take ended, the session going on, so another node of
// the cluster (the same PostgreSQL and PACS) serves it from the PACS (WADO-RS), byte for byte
// the file the lost node wrote, to the record and to the session that continues it; a PACS that
// answers garbage then is a 503 naming it, and the node serves on.
TEST(Pacs, ARunOfANodeLostWithItsDiskComesFromThePacs) {
  ASSERT_EQ(std::system("command -v Orthanc > /dev/null"), 0)
      << "Orthanc is not installed (scripts/install-deps.sh --test installs orthanc)";
  if (!have_postgres()) FAIL() << "postgresql is not installed (scripts/install-deps.sh --test)";
  const fs::path base = scratch("pacs-lost");
  const int port = 40000 + ::getpid() % 20000;
  auto pacs = std::make_unique<Orthanc>(base / "orthanc", port);
  Postgres pg(scratch("pacs-lost-pg"), 60000 + ::getpid() % 5000);
  const auto node = [&](const std::string& name) {
    return std::vector<std::string>{
        "--node-id",   name,
        "--database",  pg.url(),
        "--state-dir", (base / name).string(),
        "--pacs",      "http://127.0.0.1:" + std::to_string(port) + "/dicom-web/"};
  };
  std::string id, run1;
  {
    Daemon lost(node("n1"), scratch("pacs-lost-n1"));
    Collector c;
    c.keep_payloads = false;
    SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
    spec.record = true;
    SessionClient s(lost.url(), spec, c.handlers());
    id = s.session_id();
    ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 6; }));
    ASSERT_EQ(
        http_request(lost.url(), "PATCH", "/v1/sessions/" + id, R"({"record": false})").status,
        200);
    ASSERT_TRUE(until([&] { return metric(lost.url(), "fluoro_pacs_sent_total") == 1; }, 10s))
        << "the ended run did not reach the PACS while its session went on";
    run1 = http_request(lost.url(), "GET", "/v1/sessions/" + id + "/runs/1").body;
    ASSERT_EQ(run1.substr(128, 4), "DICM");
    std::this_thread::sleep_for(1200ms);  // a checkpoint after it
    kill(lost.pid(), SIGKILL);
  }
  Daemon other(node("n2"), scratch("pacs-lost-n2"));
  const auto from_pacs =
      http_request(other.url(), "GET", "/v1/records/" + id + "/runs/1", "", "", 15.0);
  ASSERT_EQ(from_pacs.status, 200) << from_pacs.body;
  EXPECT_TRUE(from_pacs.body == run1) << "not the file the lost node wrote";
  EXPECT_EQ(from_pacs.header("Content-Disposition"),
            "attachment; filename=\"fluoro-" + id + "-run1.dcm\"");
  // The session continued here: its run 1 (the lost part's) too.
  const auto made = http_request(other.url(), "POST", "/v1/sessions?continues=" + id, "{}",
                                 "application/json", 10.0);
  ASSERT_EQ(made.status, 201) << made.body;
  const std::string session = json::parse(made.body)["id"];
  const auto through_session =
      http_request(other.url(), "GET", "/v1/sessions/" + session + "/runs/1", "", "", 15.0);
  ASSERT_EQ(through_session.status, 200) << through_session.body;
  EXPECT_TRUE(through_session.body == run1);
  const json record = get_json(other.url(), "/v1/records/" + id);
  EXPECT_EQ(record["runs"][0]["recorded_on"], "n1");
  EXPECT_EQ(record["runs"][0]["stored"], false) << "not on this node's disk";
  // The PACS answering garbage: a 503 that names it; the node serves on.
  pacs.reset();
  {
    Garbage junk(port);
    const auto refused =
        http_request(other.url(), "GET", "/v1/records/" + id + "/runs/1", "", "", 15.0);
    EXPECT_EQ(refused.status, 503) << refused.body;
    EXPECT_NE(refused.body.find("the PACS could not give it"), std::string::npos) << refused.body;
  }
  EXPECT_EQ(http_request(other.url(), "GET", "/healthz").status, 200);
  EXPECT_EQ(http_request(other.url(), "DELETE", "/v1/sessions/" + session).status, 204);
  EXPECT_EQ(other.stop(), 0);
}

}  // namespace
}  // namespace fluoro::test
