// Records in a database the nodes share (fluorod --database postgresql://, server/src/
// record_db.h): Debian's PostgreSQL, started by the test on loopback. Two nodes see one
// another's records, the live ones within a checkpoint (a second); a database that goes away
// costs no stream and no record; a database that is not one is refused by name at the start,
// and its password never reaches a log.
#include "support/devices.h"
#include "support/postgres.h"

namespace fluoro::test {
namespace {

int pg_port() { return 60000 + ::getpid() % 5000; }

bool acked(Collector& c, std::uint64_t seq) {
  return c.wait_event([&](const protocol::Event& e) { return e.seq == seq; });
}

SessionSpec pedal_spec() {
  SessionSpec spec = small_spec(32, 20, protocol::PixelFormat::raw16);
  spec.stream = protocol::StreamMode::pedal;
  spec.pedal = false;
  return spec;
}

TEST(Database, NodesShareTheRecordsAndTheLiveOnesWithinASecond) {
  if (!have_postgres()) FAIL() << "postgresql is not installed (scripts/install-deps.sh --test)";
  Postgres pg(scratch("pg-shared"), pg_port());
  Daemon a({"--node-id", "a", "--database", pg.url()}, scratch("db-a"));
  Daemon b({"--node-id", "b", "--database", pg.url()}, scratch("db-b"));
  Collector c;
  c.keep_payloads = false;
  SessionClient s(a.url(), pedal_spec(), c.handlers());
  const std::string id = s.session_id();
  ASSERT_TRUE(acked(c, s.send(protocol::Pedal{true})));
  std::this_thread::sleep_for(700ms);
  ASSERT_TRUE(acked(c, s.send(protocol::Pedal{false})));
  std::this_thread::sleep_for(200ms);
  const json truth = get_json(a.url(), "/v1/sessions/" + id + "/record");
  ASSERT_GT(truth["pulses"].get<int>(), 5) << truth;
  // Node b reads a's live record from the database: its checkpoint, a second at most behind.
  json seen;
  EXPECT_TRUE(until(
      [&] {
        const auto r = http_request(b.url(), "GET", "/v1/records/" + id, "", "", 5.0);
        if (r.status != 200) return false;
        seen = json::parse(r.body);
        return seen["pulses"] == truth["pulses"];
      },
      3s))
      << seen;
  EXPECT_EQ(seen["live"], true);
  EXPECT_EQ(seen["node"], "a");
  EXPECT_DOUBLE_EQ(seen["air_kerma_mgy"].get<double>(), truth["air_kerma_mgy"].get<double>());
  EXPECT_EQ(seen["events"].size(), 1u);
  // Node a lists its live session once: its own line, not its checkpoint beside it.
  int lines = 0;
  const json on_a = get_json(a.url(), "/v1/records");
  for (const json& line : on_a["records"])
    if (line["id"] == id) {
      ++lines;
      EXPECT_EQ(line["pulses"], truth["pulses"]);
    }
  EXPECT_EQ(lines, 1) << on_a;
  // Continuing a record whose session is live on the node: 409, naming it.
  const auto twice =
      http_request(a.url(), "POST", "/v1/sessions?continues=" + id, "{}", "application/json", 5.0);
  EXPECT_EQ(refusal(twice), std::make_pair(409, std::string("continues"))) << twice.body;
  s.close();
  ASSERT_EQ(http_request(a.url(), "DELETE", "/v1/sessions/" + id, "", "", 5.0).status, 204);
  // Ended: b has the final record, the same as a's, and lists it.
  const json ended = get_json(b.url(), "/v1/records/" + id);
  EXPECT_EQ(ended["live"], false);
  EXPECT_EQ(ended["pulses"], truth["pulses"]);
  EXPECT_EQ(ended["end_reason"], "deleted");
  EXPECT_EQ(ended, get_json(a.url(), "/v1/records/" + id));
  bool listed = false;
  const json list = get_json(b.url(), "/v1/records");
  for (const json& line : list["records"]) listed |= line["id"] == id;
  EXPECT_TRUE(listed) << list;
  EXPECT_EQ(pg.sql("SELECT live, holder LIKE 'a/%' FROM records WHERE id = '" + id + "'"), "f|t");
  EXPECT_EQ(pg.sql("SELECT version FROM fluoro_schema"), "1");
  a.stop();
  b.stop();
  EXPECT_EQ(a.log().find(Postgres::kPassword), std::string::npos) << "the password was logged";
  EXPECT_EQ(b.log().find(Postgres::kPassword), std::string::npos) << "the password was logged";
}

// A node gone for good (SIGKILL, never restarted) leaves its live session's checkpoint: a
// node rewrites each of its live checkpoints at least every 5 s (RecordStore::kHeartbeat), so
// one older than 20 s reads as lost on the others: "live" false, "lost" true, its dose report
// PARTIAL; a client may still continue it. And `?continues=` as hostile bytes (invalid UTF-8, a
// NUL, a path, 6 KB) reaches no database: a session afresh, the node serving on.
TEST(Database, ALiveRecordWhoseNodeIsGoneReadsAsLost) {
  if (!have_postgres()) FAIL() << "postgresql is not installed (scripts/install-deps.sh --test)";
  Postgres pg(scratch("pg-lost"), pg_port());
  Daemon a({"--node-id", "a", "--database", pg.url()}, scratch("lost-a"));
  Daemon b({"--node-id", "b", "--database", pg.url()}, scratch("lost-b"));
  Collector c;
  c.keep_payloads = false;
  SessionClient s(a.url(), pedal_spec(), c.handlers());
  const std::string id = s.session_id();
  ASSERT_TRUE(acked(c, s.send(protocol::Pedal{true})));
  std::this_thread::sleep_for(300ms);
  ASSERT_TRUE(acked(c, s.send(protocol::Pedal{false})));
  // Nothing changes now, and still the checkpoint is written again within 5 s.
  const auto checkpointed = [&] {
    return pg.sql("SELECT record::json->>'checkpointed' FROM records WHERE id = '" + id + "'");
  };
  std::string first;
  ASSERT_TRUE(until([&] { return !(first = checkpointed()).empty(); }, 3s));
  std::string later;
  EXPECT_TRUE(until([&] { return (later = checkpointed()) > first; }, 7s))
      << "the unchanged checkpoint of " << first << " was not written again";
  EXPECT_FALSE(get_json(b.url(), "/v1/records/" + id).contains("lost"));
  kill(a.pid(), SIGKILL);
  // 20 s without a checkpoint, without waiting them: the row's time put back.
  pg.sql("UPDATE records SET record = replace(record, '" + later +
         "', '2026-01-01T00:00:00.000Z'), summary = replace(summary, '" + later +
         "', '2026-01-01T00:00:00.000Z') WHERE id = '" + id + "'");
  const json r = get_json(b.url(), "/v1/records/" + id);
  EXPECT_EQ(r["live"], false) << r;
  EXPECT_EQ(r["lost"], true);
  EXPECT_EQ(r["ended"], nullptr);
  EXPECT_EQ(r["node"], "a");
  bool listed = false;
  const json list = get_json(b.url(), "/v1/records");
  for (const json& line : list["records"])
    if (line["id"] == id) {
      listed = true;
      EXPECT_EQ(line["live"], false);
      EXPECT_EQ(line["lost"], true);
    }
  EXPECT_TRUE(listed) << list;
  const auto rdsr = http_request(b.url(), "GET", "/v1/records/" + id + "/rdsr", "", "", 10.0);
  ASSERT_EQ(rdsr.status, 200) << rdsr.body;
  EXPECT_EQ(rdsr.body.substr(128, 4), "DICM");
  EXPECT_NE(rdsr.body.find("PARTIAL"), std::string::npos) << "a lost record's report is partial";
  // Hostile continuations: each a session afresh (its record its own), nothing asked of the
  // database with them, the node serving on.
  for (const std::string& q :
       {std::string("%FF%FE%80"), std::string("a%00b"), std::string("..%2F..%2Fetc%2Fpasswd"),
        std::string(6000, 'x'), std::string("a%27%3B%20DROP%20TABLE%20records%3B--")}) {
    const auto made = http_request(b.url(), "POST", "/v1/sessions?continues=" + q, "{}",
                                   "application/json", 10.0);
    ASSERT_EQ(made.status, 201) << q.substr(0, 40) << ": " << made.body.substr(0, 300);
    const json m = json::parse(made.body);
    EXPECT_EQ(m["record_id"], m["id"]) << q.substr(0, 40);
    EXPECT_EQ(
        http_request(b.url(), "DELETE", "/v1/sessions/" + m["id"].get<std::string>(), "", "", 10.0)
            .status,
        204);
  }
  EXPECT_EQ(pg.sql("SELECT count(*) FROM records"), "6") << "the table is whole";
  // A client may still continue the lost record: the same record, live again on b.
  const auto back =
      http_request(b.url(), "POST", "/v1/sessions?continues=" + id, "{}", "application/json", 10.0);
  ASSERT_EQ(back.status, 201) << back.body;
  const json continued = json::parse(back.body);
  EXPECT_EQ(continued["record_id"], id);
  const json now = get_json(b.url(), "/v1/records/" + id);
  EXPECT_EQ(now["live"], true);
  EXPECT_FALSE(now.contains("lost")) << now.dump().substr(0, 300);
  EXPECT_EQ(now["continued_from"], "a");
  b.stop();
}

// The database goes away mid-session: the streams go on, an ended record is kept in memory
// (and served), the errors are counted and logged once; once the database is back the record
// reaches it, and a restarted fluorod finds it there.
TEST(Database, ADatabaseThatGoesAwayCostsNoStreamAndNoRecord) {
  if (!have_postgres()) FAIL() << "postgresql is not installed (scripts/install-deps.sh --test)";
  Postgres pg(scratch("pg-away"), pg_port());
  const fs::path dir = scratch("db-away");
  std::string ended_id;
  {
    Daemon d({"--database", pg.url()}, dir);
    Collector watching, ending;
    watching.keep_payloads = ending.keep_payloads = false;
    SessionClient live(d.url(), small_spec(32, 20), watching.handlers());
    auto doomed = std::make_unique<SessionClient>(d.url(), pedal_spec(), ending.handlers());
    ended_id = doomed->session_id();
    ASSERT_TRUE(acked(ending, doomed->send(protocol::Pedal{true})));
    std::this_thread::sleep_for(500ms);
    ASSERT_TRUE(acked(ending, doomed->send(protocol::Pedal{false})));
    pg.stop();
    doomed->close();
    doomed.reset();
    ASSERT_EQ(http_request(d.url(), "DELETE", "/v1/sessions/" + ended_id, "", "", 10.0).status,
              204);
    const std::size_t frames = watching.frame_count();
    const json kept = get_json(d.url(), "/v1/records/" + ended_id);
    EXPECT_EQ(kept["live"], false);
    EXPECT_GT(kept["pulses"].get<int>(), 3);
    std::this_thread::sleep_for(2s);  // two checkpoints refused
    EXPECT_GE(watching.frame_count(), frames + 20) << "the stream stalled with the database";
    const auto m = http_request(d.url(), "GET", "/metrics", "", "", 5.0);
    EXPECT_EQ(m.body.find("fluoro_record_write_errors_total 0\n"), std::string::npos) << m.body;
    // Back: the record refused goes to the database with the next checkpoint.
    pg.start();
    EXPECT_TRUE(until(
        [&] { return pg.sql("SELECT live FROM records WHERE id = '" + ended_id + "'") == "f"; },
        10s))
        << pg.sql("SELECT id, live FROM records");
    d.stop();
    const std::string log = d.log();
    EXPECT_NE(log.find("not written (kept in memory)"), std::string::npos);
    EXPECT_NE(log.find("records are written again"), std::string::npos);
    EXPECT_NE(log.find("fluoro:...@127.0.0.1"), std::string::npos) << "the server is named";
    EXPECT_EQ(log.find(Postgres::kPassword), std::string::npos) << "the password was logged";
  }
  Daemon again({"--database", pg.url()}, scratch("db-away-again"));
  const json r = get_json(again.url(), "/v1/records/" + ended_id);
  EXPECT_EQ(r["live"], false);
  EXPECT_EQ(r["end_reason"], "deleted");
}

TEST(Database, AHostileDatabaseIsRefusedAtTheStartByName) {
  if (!have_postgres()) FAIL() << "postgresql is not installed (scripts/install-deps.sh --test)";
  const auto refused = [](const std::string& url) -> std::string {
    try {
      Daemon d({"--database", url});
      d.stop();
      return "";
    } catch (const std::exception& e) {
      return e.what();
    }
  };
  std::string why = refused("mysql://root@127.0.0.1/x");
  EXPECT_NE(why.find("is not a postgresql:// URL"), std::string::npos) << why;
  Postgres pg(scratch("pg-hostile"), pg_port());
  why = refused(pg.url("wrong-pw"));
  EXPECT_NE(why.find("password authentication failed"), std::string::npos) << why;
  EXPECT_NE(why.find("postgresql://fluoro:...@127.0.0.1"), std::string::npos) << why;
  EXPECT_EQ(why.find("wrong-pw"), std::string::npos) << why;
  // Nothing listens there: refused within the connect timeout, named.
  why = refused("postgresql://fluoro:" + std::string(Postgres::kPassword) +
                "@127.0.0.1:" + std::to_string(pg_port() + 1) + "/postgres");
  EXPECT_NE(why.find("Connection refused"), std::string::npos) << why;
  EXPECT_EQ(why.find(Postgres::kPassword), std::string::npos) << why;
  // A schema a newer fluorod wrote.
  { Daemon first({"--database", pg.url()}); }
  pg.sql("UPDATE fluoro_schema SET version = 99");
  why = refused(pg.url());
  EXPECT_NE(why.find("its schema is version 99, newer than this fluorod's 1"), std::string::npos)
      << why;
}

}  // namespace
}  // namespace fluoro::test
