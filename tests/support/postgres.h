// Debian's PostgreSQL 15 on loopback for the tests of --database: a cluster of its own in a
// scratch folder (initdb), a user with a password (scram-sha-256 over TCP), started and
// stopped with pg_ctl. Run as root (CI), the server runs as the postgres user Debian made.
#pragma once

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

#include "support/daemon.h"

namespace fluoro::test {

inline const char* kPostgresBin = "/usr/lib/postgresql/15/bin";

inline bool have_postgres() {
  return std::filesystem::exists(std::string(kPostgresBin) + "/initdb");
}

class Postgres {
 public:
  static constexpr const char* kPassword = "s3cret-pw";

  Postgres(const fs::path& dir, int port) : dir_(dir), port_(port) {
    fs::create_directories(dir_);
    std::ofstream(dir_ / "pw") << kPassword << "\n";
    if (::getuid() == 0) {
      run("chown -R postgres:postgres " + dir_.string());
      as_ = "runuser -u postgres -- ";
    }
    run(as_ + kPostgresBin + "/initdb -D " + (dir_ / "data").string() + " -U fluoro --pwfile=" +
        (dir_ / "pw").string() + " --auth-local=trust --auth-host=scram-sha-256 -E UTF8 > " +
        (dir_ / "initdb.log").string() + " 2>&1");
    start();
  }
  ~Postgres() {
    std::system((as_ + kPostgresBin + "/pg_ctl -D " + (dir_ / "data").string() +
                 " -m immediate stop > /dev/null 2>&1")
                    .c_str());
  }
  void start() {
    run(as_ + kPostgresBin + "/pg_ctl -D " + (dir_ / "data").string() + " -l " +
        (dir_ / "server.log").string() + " -w -o \"-p " + std::to_string(port_) + " -k " +
        dir_.string() + " -c listen_addresses=127.0.0.1 -c fsync=off\" start > /dev/null");
  }
  // Gone at once, as a crashed or unplugged database server is.
  void stop() {
    run(as_ + kPostgresBin + "/pg_ctl -D " + (dir_ / "data").string() +
        " -m immediate stop > /dev/null");
  }
  std::string url(const std::string& password = kPassword) const {
    return "postgresql://fluoro:" + password + "@127.0.0.1:" + std::to_string(port_) + "/postgres";
  }
  // psql's answer to one statement (unaligned, tuples only).
  std::string sql(const std::string& statement) const {
    const fs::path out = dir_ / "psql.out";
    run(as_ + kPostgresBin + "/psql -h " + dir_.string() + " -p " + std::to_string(port_) +
        " -U fluoro -d postgres -At -c \"" + statement + "\" > " + out.string() + " 2>&1");
    std::ifstream in(out);
    std::string s((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    while (!s.empty() && s.back() == '\n') s.pop_back();
    return s;
  }

 private:
  static void run(const std::string& cmd) {
    if (std::system(cmd.c_str()) != 0) throw std::runtime_error("failed: " + cmd);
  }
  fs::path dir_;
  int port_;
  std::string as_;
};

}  // namespace fluoro::test
