// Where the session records (records.h) are kept once written: SQLite in a file under
// --state-dir (Debian libsqlite3), or a PostgreSQL server the nodes of a cluster share
// (--database postgresql://..., Debian libpq). One table of rows, each a record's JSON and the
// columns its list and its writer need. Schemas are versioned, one migration a step, each
// backend's list of them in its own file; a database newer than this build is refused.
//
// A row has a holder: the process writing it (RecordStore's token). A write by anyone else is
// refused (put returns false), so that a node that lost its session to another (a client that
// recreated it there, record.h's continuation) cannot overwrite the other's record; take()
// hands a row to a new holder. Not thread-safe: RecordStore calls it under its mutex. Every
// call throws std::runtime_error naming the database on failure (the server went away, a full
// disk); the next call reconnects.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace fluoro::server {

class RecordDb {
 public:
  struct Row {
    std::string id, owner, started;  // started: ISO 8601, as the record says
    bool live = false;               // a live session's checkpoint, not its final record
    std::string holder;
    std::string summary, record;  // JSON texts (record empty in a list)
  };
  // url empty: SQLite in DIR/records.sqlite3 (the folder made if need be; never through a
  // link). Otherwise postgresql://user:password@host:port/db (or postgres://). Connects and
  // migrates, or throws naming the file or the server (never its password).
  static std::unique_ptr<RecordDb> open(const std::string& state_dir, const std::string& url);
  virtual ~RecordDb() = default;

  virtual bool put(const Row& r) = 0;  // false: another holder has it
  virtual std::optional<Row> get(const std::string& id) = 0;
  // Row id, now `holder`'s; nullopt when there is none.
  virtual std::optional<Row> take(const std::string& id, const std::string& holder) = 0;
  // The newest `limit` rows (owner's when given), newest first, without their record text.
  virtual std::vector<Row> list(const std::optional<std::string>& owner, std::size_t limit) = 0;
  virtual const std::string& name() const = 0;  // for messages: the file, or the server's URL
};

// The SQLite and PostgreSQL backends (record_db_sqlite.cpp, record_db_postgres.cpp).
std::unique_ptr<RecordDb> open_sqlite_records(const std::string& state_dir);
std::unique_ptr<RecordDb> open_postgres_records(const std::string& url);
// url without its password ("postgresql://fluoro:...@host/db"), for messages and logs.
std::string redacted_url(const std::string& url);

}  // namespace fluoro::server
