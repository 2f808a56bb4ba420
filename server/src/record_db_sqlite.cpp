// The records in SQLite (record_db.h): DIR/records.sqlite3, WAL, one connection.
#include <sqlite3.h>

#include <filesystem>
#include <iterator>
#include <stdexcept>

#include "record_db.h"

namespace fluoro::server {
namespace {

// The schema, one step a version: kMigrations[v - 1] takes a database from v - 1 to v
// (PRAGMA user_version). Never edit a step once released; add one.
const char* const kMigrations[] = {
    // 1: the records, their owner for the list's filter, the summary line ready.
    "CREATE TABLE records (seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, "
    "owner TEXT NOT NULL, started TEXT NOT NULL, summary TEXT NOT NULL, record TEXT NOT NULL);"
    "CREATE INDEX records_owner ON records (owner, seq);",
    // 2: live sessions' checkpoints, and who writes each row.
    "ALTER TABLE records ADD COLUMN live INTEGER NOT NULL DEFAULT 0;"
    "ALTER TABLE records ADD COLUMN holder TEXT NOT NULL DEFAULT '';",
};
constexpr int kSchemaVersion = int(std::size(kMigrations));

// A statement, finalized when it goes.
struct Statement {
  Statement(sqlite3* db, const char* sql) : db(db) {
    if (sqlite3_prepare_v2(db, sql, -1, &s, nullptr) != SQLITE_OK)
      throw std::runtime_error(sqlite3_errmsg(db));
  }
  ~Statement() { sqlite3_finalize(s); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;
  void text(int k, const std::string& v) {
    sqlite3_bind_text(s, k, v.data(), int(v.size()), SQLITE_TRANSIENT);
  }
  std::string column(int k) {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(s, k));
    return p ? std::string(p, std::size_t(sqlite3_column_bytes(s, k))) : std::string();
  }
  bool row() {  // the next row, or false when done; throws on an error
    const int rc = sqlite3_step(s);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    throw std::runtime_error(sqlite3_errmsg(db));
  }
  sqlite3* db;
  sqlite3_stmt* s = nullptr;
};

class SqliteRecords final : public RecordDb {
 public:
  explicit SqliteRecords(const std::string& state_dir) {
    std::error_code ec;
    std::filesystem::create_directories(state_dir, ec);
    if (ec) throw std::runtime_error("--state-dir " + state_dir + ": " + ec.message());
    path_ = (std::filesystem::path(state_dir) / "records.sqlite3").string();
    const int rc = sqlite3_open_v2(
        path_.c_str(), &db_,
        SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOFOLLOW | SQLITE_OPEN_FULLMUTEX,
        nullptr);
    if (rc != SQLITE_OK) {
      const std::string why = db_ ? sqlite3_errmsg(db_) : sqlite3_errstr(rc);
      sqlite3_close(db_);
      throw std::runtime_error(path_ + ": " + why);
    }
    try {
      sqlite3_busy_timeout(db_, 2000);
      migrate();
      // WAL: a record written is one append, and a reader never waits for it.
      exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=NORMAL;");
    } catch (const std::exception& e) {
      sqlite3_close(db_);
      throw std::runtime_error(path_ + ": " + e.what());
    }
  }
  ~SqliteRecords() override { sqlite3_close(db_); }

  bool put(const Row& r) override {
    Statement q(db_,
                "INSERT INTO records (id, owner, started, live, holder, summary, record) VALUES "
                "(?1, ?2, ?3, ?4, ?5, ?6, ?7) ON CONFLICT (id) DO UPDATE SET owner = ?2, "
                "started = ?3, live = ?4, summary = ?6, record = ?7 WHERE holder = ?5");
    q.text(1, r.id);
    q.text(2, r.owner);
    q.text(3, r.started);
    sqlite3_bind_int(q.s, 4, r.live ? 1 : 0);
    q.text(5, r.holder);
    q.text(6, r.summary);
    q.text(7, r.record);
    while (q.row()) {
    }
    return sqlite3_changes(db_) > 0;
  }

  std::optional<Row> get(const std::string& id) override {
    Statement q(db_,
                "SELECT owner, started, live, holder, summary, record FROM records "
                "WHERE id = ?1");
    q.text(1, id);
    if (!q.row()) return std::nullopt;
    return read(q, id);
  }

  std::optional<Row> take(const std::string& id, const std::string& holder) override {
    Statement q(db_,
                "UPDATE records SET holder = ?2 WHERE id = ?1 "
                "RETURNING owner, started, live, holder, summary, record");
    q.text(1, id);
    q.text(2, holder);
    if (!q.row()) return std::nullopt;
    Row r = read(q, id);
    while (q.row()) {
    }
    return r;
  }

  std::vector<Row> list(const std::optional<std::string>& owner, std::size_t limit) override {
    Statement q(db_, owner ? "SELECT id, owner, started, live, holder, summary FROM records "
                             "WHERE owner = ?1 ORDER BY seq DESC LIMIT ?2"
                           : "SELECT id, owner, started, live, holder, summary FROM records "
                             "ORDER BY seq DESC LIMIT ?2");
    if (owner) q.text(1, *owner);
    sqlite3_bind_int64(q.s, 2, sqlite3_int64(limit));
    std::vector<Row> out;
    while (q.row())
      out.push_back({q.column(0), q.column(1), q.column(2), sqlite3_column_int(q.s, 3) != 0,
                     q.column(4), q.column(5), ""});
    return out;
  }

  const std::string& name() const override { return path_; }

 private:
  static Row read(Statement& q, const std::string& id) {
    return {id,          q.column(0), q.column(1), sqlite3_column_int(q.s, 2) != 0,
            q.column(3), q.column(4), q.column(5)};
  }

  void exec(const char* sql) {
    char* error = nullptr;
    if (sqlite3_exec(db_, sql, nullptr, nullptr, &error) != SQLITE_OK) {
      const std::string why = error ? error : sqlite3_errmsg(db_);
      sqlite3_free(error);
      throw std::runtime_error(why);
    }
  }

  void migrate() {
    int version = 0;
    {
      Statement q(db_, "PRAGMA user_version");  // fails on a file that is not a database
      if (q.row()) version = sqlite3_column_int(q.s, 0);
    }
    if (version > kSchemaVersion)
      throw std::runtime_error("its schema is version " + std::to_string(version) +
                               ", newer than this fluorod's " + std::to_string(kSchemaVersion) +
                               " (a newer fluorod wrote it)");
    for (int v = version; v < kSchemaVersion; ++v) {
      exec("BEGIN IMMEDIATE");
      try {
        exec(kMigrations[v]);
        exec(("PRAGMA user_version = " + std::to_string(v + 1)).c_str());
        exec("COMMIT");
      } catch (...) {
        sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
        throw;
      }
    }
  }

  sqlite3* db_ = nullptr;
  std::string path_;
};

}  // namespace

std::unique_ptr<RecordDb> open_sqlite_records(const std::string& state_dir) {
  return std::make_unique<SqliteRecords>(state_dir);
}

}  // namespace fluoro::server
