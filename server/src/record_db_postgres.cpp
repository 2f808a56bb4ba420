// The records in PostgreSQL (record_db.h), shared by the nodes of a cluster: one connection,
// libpq (Debian libpq-dev), reconnected when the server went away.
#include <libpq-fe.h>

#include <iterator>
#include <stdexcept>
#include <vector>

#include "record_db.h"

namespace fluoro::server {

std::string redacted_url(const std::string& url) {
  const auto scheme = url.find("://");
  const auto at = url.rfind('@');
  if (scheme == std::string::npos || at == std::string::npos || at < scheme) return url;
  const std::string user = url.substr(scheme + 3, at - scheme - 3);
  const auto colon = user.find(':');
  if (colon == std::string::npos) return url;
  return url.substr(0, scheme + 3) + user.substr(0, colon) + ":...@" + url.substr(at + 1);
}

namespace {

// The schema, one step a version: kMigrations[v - 1] takes a database from v - 1 to v (the one
// row of fluoro_schema). Never edit a step once released; add one.
const char* const kMigrations[] = {
    // 1: the records, their owner for the list's filter, the summary line ready; live
    // sessions' checkpoints and who writes each row.
    "CREATE TABLE records (seq BIGSERIAL PRIMARY KEY, id TEXT NOT NULL UNIQUE, "
    "owner TEXT NOT NULL, started TEXT NOT NULL, live BOOLEAN NOT NULL, holder TEXT NOT NULL, "
    "summary TEXT NOT NULL, record TEXT NOT NULL);"
    "CREATE INDEX records_owner ON records (owner, seq);",
};
constexpr int kSchemaVersion = int(std::size(kMigrations));
constexpr long kMigrationLock = 0x666c756f726f;  // "fluoro": nodes starting at once migrate once

// The first line of libpq's message.
std::string first_line(const char* m) {
  std::string s = m ? m : "";
  if (const auto nl = s.find('\n'); nl != std::string::npos) s.resize(nl);
  return s.empty() ? "no answer" : s;
}

class Result {
 public:
  explicit Result(PGresult* r) : r_(r) {}
  ~Result() { PQclear(r_); }
  Result(Result&& o) noexcept : r_(o.r_) { o.r_ = nullptr; }
  Result(const Result&) = delete;
  Result& operator=(const Result&) = delete;
  int rows() const { return PQntuples(r_); }
  std::string at(int row, int col) const {
    return std::string(PQgetvalue(r_, row, col), std::size_t(PQgetlength(r_, row, col)));
  }
  bool changed() const { return std::string(PQcmdTuples(r_)) != "0"; }
  PGresult* raw() const { return r_; }

 private:
  PGresult* r_;
};

class PostgresRecords final : public RecordDb {
 public:
  explicit PostgresRecords(std::string url) : url_(std::move(url)), name_(redacted_url(url_)) {
    connect();
    migrate();
  }
  ~PostgresRecords() override { PQfinish(conn_); }

  bool put(const Row& r) override {
    return query(
               "INSERT INTO records (id, owner, started, live, holder, summary, record) "
               "VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT (id) DO UPDATE SET "
               "owner = EXCLUDED.owner, started = EXCLUDED.started, live = EXCLUDED.live, "
               "summary = EXCLUDED.summary, record = EXCLUDED.record "
               "WHERE records.holder = EXCLUDED.holder",
               {r.id, r.owner, r.started, r.live ? "true" : "false", r.holder, r.summary, r.record})
        .changed();
  }

  std::optional<Row> get(const std::string& id) override {
    Result q = query(
        "SELECT owner, started, live, holder, summary, record FROM records "
        "WHERE id = $1",
        {id});
    if (q.rows() == 0) return std::nullopt;
    return read(q, id);
  }

  std::optional<Row> take(const std::string& id, const std::string& holder) override {
    Result q = query(
        "UPDATE records SET holder = $2 WHERE id = $1 "
        "RETURNING owner, started, live, holder, summary, record",
        {id, holder});
    if (q.rows() == 0) return std::nullopt;
    return read(q, id);
  }

  std::vector<Row> list(const std::optional<std::string>& owner, std::size_t limit) override {
    const std::string n = std::to_string(limit);
    Result q = owner ? query(
                           "SELECT id, owner, started, live, holder, summary FROM records "
                           "WHERE owner = $1 ORDER BY seq DESC LIMIT $2",
                           {*owner, n})
                     : query(
                           "SELECT id, owner, started, live, holder, summary FROM records "
                           "ORDER BY seq DESC LIMIT $1",
                           {n});
    std::vector<Row> out;
    out.reserve(std::size_t(q.rows()));
    for (int i = 0; i < q.rows(); ++i)
      out.push_back(
          {q.at(i, 0), q.at(i, 1), q.at(i, 2), q.at(i, 3) == "t", q.at(i, 4), q.at(i, 5), ""});
    return out;
  }

  const std::string& name() const override { return name_; }

 private:
  static Row read(const Result& q, const std::string& id) {
    return {id, q.at(0, 0), q.at(0, 1), q.at(0, 2) == "t", q.at(0, 3), q.at(0, 4), q.at(0, 5)};
  }

  void connect() {
    if (conn_ && PQstatus(conn_) == CONNECTION_OK) return;
    PQfinish(conn_);
    // Bounds on a server that went away or hangs; the URL's own settings come later and win.
    const char* keys[] = {"connect_timeout",
                          "tcp_user_timeout",
                          "keepalives_idle",
                          "options",
                          "application_name",
                          "dbname",
                          nullptr};
    const char* values[] = {"3",       "5000",       "5",    "-c statement_timeout=5000",
                            "fluorod", url_.c_str(), nullptr};
    conn_ = PQconnectdbParams(keys, values, 1);
    if (PQstatus(conn_) != CONNECTION_OK) {
      const std::string why = first_line(PQerrorMessage(conn_));
      PQfinish(conn_);
      conn_ = nullptr;
      throw std::runtime_error(name_ + ": " + why);
    }
  }

  // One statement with its parameters, as text. A connection that broke is made again and the
  // statement sent once more (each here may be repeated: an upsert, a read, a take by the same
  // holder); any other failure throws naming the server.
  Result query(const char* sql, const std::vector<std::string>& params) {
    for (const std::string& p : params)
      if (p.find('\0') != std::string::npos)  // a C string would cut it: another id
        throw std::invalid_argument("a NUL byte in a record's field");
    for (int attempt = 0;; ++attempt) {
      connect();
      std::vector<const char*> values;
      values.reserve(params.size());
      for (const std::string& p : params) values.push_back(p.c_str());
      Result r(PQexecParams(conn_, sql, int(values.size()), nullptr, values.data(), nullptr,
                            nullptr, 0));
      const ExecStatusType status = PQresultStatus(r.raw());
      if (status == PGRES_COMMAND_OK || status == PGRES_TUPLES_OK) return r;
      const std::string why = first_line(PQerrorMessage(conn_));
      if (PQstatus(conn_) == CONNECTION_OK || attempt > 0)
        throw std::runtime_error(name_ + ": " + why);
    }
  }

  void exec(const char* sql) {
    Result r(PQexec(conn_, sql));
    const ExecStatusType status = PQresultStatus(r.raw());
    if (status != PGRES_COMMAND_OK && status != PGRES_TUPLES_OK)
      throw std::runtime_error(name_ + ": " + first_line(PQerrorMessage(conn_)));
  }

  // Under an advisory lock, so that nodes starting together migrate once.
  void migrate() {
    exec("BEGIN");
    try {
      exec(("SELECT pg_advisory_xact_lock(" + std::to_string(kMigrationLock) + ")").c_str());
      exec("CREATE TABLE IF NOT EXISTS fluoro_schema (version INTEGER NOT NULL)");
      Result q(PQexec(conn_, "SELECT version FROM fluoro_schema"));
      if (PQresultStatus(q.raw()) != PGRES_TUPLES_OK)
        throw std::runtime_error(name_ + ": " + first_line(PQerrorMessage(conn_)));
      int version = 0;
      if (q.rows() == 0)
        exec("INSERT INTO fluoro_schema VALUES (0)");
      else
        version = std::stoi(q.at(0, 0));
      if (version > kSchemaVersion)
        throw std::runtime_error(name_ + ": its schema is version " + std::to_string(version) +
                                 ", newer than this fluorod's " + std::to_string(kSchemaVersion) +
                                 " (a newer fluorod wrote it)");
      for (int v = version; v < kSchemaVersion; ++v) {
        exec(kMigrations[v]);
        exec(("UPDATE fluoro_schema SET version = " + std::to_string(v + 1)).c_str());
      }
      exec("COMMIT");
    } catch (...) {
      PQclear(PQexec(conn_, "ROLLBACK"));
      throw;
    }
  }

  const std::string url_, name_;
  PGconn* conn_ = nullptr;
};

}  // namespace

std::unique_ptr<RecordDb> open_postgres_records(const std::string& url) {
  return std::make_unique<PostgresRecords>(url);
}

std::unique_ptr<RecordDb> RecordDb::open(const std::string& state_dir, const std::string& url) {
  if (url.empty()) return open_sqlite_records(state_dir);
  if (url.rfind("postgresql://", 0) == 0 || url.rfind("postgres://", 0) == 0)
    return open_postgres_records(url);
  throw std::invalid_argument("--database: '" + redacted_url(url) +
                              "' is not a postgresql:// URL (without --database the records "
                              "are kept in SQLite under --state-dir)");
}

}  // namespace fluoro::server
