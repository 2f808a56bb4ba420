#include "pacs.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <stdexcept>
#include <vector>

#include "files.h"
#include "fluoro/protocol/client.h"
#include "fluoro/protocol/messages.h"
#include "log.h"

namespace fluoro::server {
namespace fs = std::filesystem;

namespace {

constexpr auto kFirstBackoff = std::chrono::seconds(1);
constexpr auto kLastBackoff = std::chrono::seconds(60);
constexpr double kPostTimeoutS = 10;  // a PACS slower than this is tried again later
const char* const kBoundary = "fluoro-stow-rs-7f3a9c";

std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path + ": cannot read it");
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

bool uid(const std::string& u) {
  return !u.empty() && u.size() <= 64 &&
         std::all_of(u.begin(), u.end(), [](char c) { return (c >= '0' && c <= '9') || c == '.'; });
}

// The first part of a multipart/related answer, or throws saying what it is instead.
std::string first_part(const protocol::HttpReply& r) {
  const std::string type = r.header("Content-Type");
  const auto at = type.find("boundary=");
  if (type.rfind("multipart/related", 0) != 0 || at == std::string::npos)
    throw std::runtime_error("not a multipart/related answer (Content-Type '" +
                             protocol::printable(type.substr(0, 80)) + "')");
  std::string boundary = type.substr(at + 9);
  boundary = boundary.substr(0, boundary.find(';'));
  if (boundary.size() >= 2 && boundary.front() == '"' && boundary.back() == '"')
    boundary = boundary.substr(1, boundary.size() - 2);
  if (boundary.empty() || boundary.size() > 200)
    throw std::runtime_error("a multipart answer without a usable boundary");
  const std::string dash = "--" + boundary;
  const auto start = r.body.find(dash);
  const auto head = start == std::string::npos ? start : r.body.find("\r\n\r\n", start);
  const auto end = head == std::string::npos ? head : r.body.find("\r\n" + dash, head + 4);
  if (end == std::string::npos) throw std::runtime_error("a multipart answer without a whole part");
  std::string part = r.body.substr(head + 4, end - head - 4);
  if (part.size() < 132 || part.compare(128, 4, "DICM") != 0)
    throw std::runtime_error("its part is not a DICOM file");
  return part;
}

}  // namespace

std::optional<std::string> PacsSender::retrieve(const std::string& study, const std::string& series,
                                                const std::string& sop) const {
  if (!uid(study) || !uid(series) || !uid(sop)) return std::nullopt;
  const protocol::HttpReply r = protocol::http_request(
      base_, "GET", target_ + "/" + study + "/series/" + series + "/instances/" + sop, "", "",
      kPostTimeoutS);
  if (r.status == 404) return std::nullopt;
  if (r.status != 200) throw std::runtime_error("HTTP " + std::to_string(r.status));
  std::string part = first_part(r);
  // Its own SOP Instance UID, as a UI value (padded to even length with a NUL).
  if (part.find(sop) == std::string::npos)
    throw std::runtime_error("it answered with another instance");
  return part;
}

PacsSender::PacsSender(const std::string& url, const std::string& state_dir, std::int64_t max_bytes)
    : dir_((fs::path(state_dir) / "pacs").string()), max_bytes_(max_bytes) {
  if (state_dir.empty())
    throw std::runtime_error("--pacs needs --state-dir: its queue is kept there");
  const auto scheme = url.find("://");
  if (scheme == std::string::npos ||
      (url.compare(0, scheme, "http") != 0 && url.compare(0, scheme, "https") != 0))
    throw std::runtime_error("--pacs " + url + ": not an http:// or https:// DICOMweb URL");
  const auto path = url.find('/', scheme + 3);
  base_ = url.substr(0, path);
  std::string root = path == std::string::npos ? "" : url.substr(path);
  while (!root.empty() && root.back() == '/') root.pop_back();
  target_ = root + "/studies";
  std::error_code ec;
  fs::create_directories(dir_, ec);
  if (ec) throw std::runtime_error("--pacs: " + dir_ + ": " + ec.message());
  if (fs::symlink_status(dir_).type() != fs::file_type::directory)
    throw std::runtime_error("--pacs: " + dir_ + " is not a folder (a link is refused)");
  scan();
  worker_ = std::thread([this] { work(); });
}

PacsSender::~PacsSender() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
  }
  wake_.notify_all();
  worker_.join();
}

void PacsSender::scan() {
  std::vector<std::pair<std::string, std::int64_t>> found;
  for (const fs::directory_entry& e : fs::directory_iterator(dir_)) {
    const std::string name = e.path().filename().string();
    if (e.symlink_status().type() != fs::file_type::regular) continue;
    if (e.path().extension() == ".tmp") {  // half written when the node stopped
      std::error_code ec;
      fs::remove(e.path(), ec);
      continue;
    }
    if (e.path().extension() != ".dcm" || name.size() < 14 || name[12] != '-') continue;
    std::error_code ec;
    found.emplace_back(e.path().string(), std::int64_t(fs::file_size(e.path(), ec)));
    next_ = std::max<std::uint64_t>(next_, std::stoull(name.substr(0, 12)) + 1);
  }
  std::sort(found.begin(), found.end());  // numbered: the oldest first
  for (auto& [path, bytes] : found) {
    queue_.push_back({path, bytes});
    counts_.queued_bytes += bytes;
  }
  counts_.queued = queue_.size();
  if (!queue_.empty())
    FLUORO_LOG(info, dir_ << ": " << queue_.size() << " object(s) still to send to the PACS");
}

void PacsSender::send(const std::string& name, std::function<std::string()> make) {
  {
    std::lock_guard lock(mutex_);
    pending_.emplace_back(name, std::move(make));
  }
  wake_.notify_one();
}

void PacsSender::send_file(const std::string& name, const std::string& path) {
  try {
    enqueue(name, "", path);
  } catch (const std::exception& e) {
    std::lock_guard lock(mutex_);
    ++counts_.dropped;
    FLUORO_LOG(error, "PACS: " << name << " not queued: " << e.what());
  }
  wake_.notify_one();
}

void PacsSender::enqueue(const std::string& name, const std::string& bytes,
                         const std::string& link_from) {
  std::string path;
  {
    std::lock_guard lock(mutex_);
    char number[16];
    std::snprintf(number, sizeof number, "%012llu", static_cast<unsigned long long>(next_++));
    path = dir_ + "/" + number + "-" + name + ".dcm";
  }
  std::int64_t size = 0;
  if (!link_from.empty()) {
    // A hard link: the run's file may be removed for the budget before it is sent.
    if (::link(link_from.c_str(), path.c_str()) != 0) write_whole(path, read_file(link_from));
    std::error_code ec;
    size = std::int64_t(fs::file_size(path, ec));
  } else {
    write_whole(path, bytes);
    size = std::int64_t(bytes.size());
  }
  std::lock_guard lock(mutex_);
  queue_.push_back({path, size});
  counts_.queued_bytes += size;
  // Bounded: the oldest go first (never the one just queued).
  while (counts_.queued_bytes > max_bytes_ && queue_.size() > 1) {
    const Queued old = queue_.front();
    queue_.pop_front();
    ::unlink(old.path.c_str());
    counts_.queued_bytes -= old.bytes;
    ++counts_.dropped;
    FLUORO_LOG(error,
               "PACS: " << old.path << " dropped unsent: the queue is past --pacs-queue-mib");
  }
  counts_.queued = queue_.size();
}

void PacsSender::make_pending() {
  for (;;) {
    std::pair<std::string, std::function<std::string()>> job;
    {
      std::lock_guard lock(mutex_);
      if (pending_.empty()) return;
      job = std::move(pending_.front());
      pending_.pop_front();
    }
    try {
      enqueue(job.first, job.second(), "");
    } catch (const std::exception& e) {
      std::lock_guard lock(mutex_);
      ++counts_.dropped;
      FLUORO_LOG(error, "PACS: " << job.first << " not queued: " << e.what());
    }
  }
}

bool PacsSender::post(const Queued& q) {
  const std::string object = read_file(q.path);
  std::string body = std::string("--") + kBoundary + "\r\nContent-Type: application/dicom\r\n\r\n";
  body += object;
  body += std::string("\r\n--") + kBoundary + "--\r\n";
  const protocol::HttpReply r = protocol::http_request(
      base_, "POST", target_, body,
      std::string("multipart/related; type=\"application/dicom\"; boundary=") + kBoundary,
      kPostTimeoutS);
  // 200: stored; 202: stored with warnings, unless its Failed SOP Sequence (0008,1198) lists it.
  const bool failed_sop = r.body.find("\"00081198\"") != std::string::npos &&
                          r.body.find("\"00081197\"") != std::string::npos;
  if ((r.status == 200 || r.status == 202) && !failed_sop) return true;
  if (r.status >= 400 && r.status < 500 && r.status != 408 && r.status != 429) {
    std::lock_guard lock(mutex_);
    ++counts_.dropped;
    FLUORO_LOG(error, "PACS: " << q.path << " refused for good (HTTP " << r.status << "): dropped; "
                               << protocol::printable(r.body.substr(0, 200)));
    return false;
  }
  if (failed_sop) {
    std::lock_guard lock(mutex_);
    ++counts_.dropped;
    FLUORO_LOG(error, "PACS: " << q.path << " refused (a failed SOP in its answer): dropped");
    return false;
  }
  throw std::runtime_error("HTTP " + std::to_string(r.status));
}

void PacsSender::work() {
  auto backoff = std::chrono::duration_cast<std::chrono::milliseconds>(kFirstBackoff);
  bool failing = false;
  for (;;) {
    make_pending();
    Queued q;
    {
      std::unique_lock lock(mutex_);
      wake_.wait(lock, [&] { return stopping_ || !pending_.empty() || !queue_.empty(); });
      if (stopping_) break;
      if (queue_.empty()) continue;
      q = queue_.front();
    }
    bool stored = false;
    try {
      stored = post(q);
      if (failing) FLUORO_LOG(info, "PACS: " << base_ << " takes objects again");
      failing = false;
      backoff = std::chrono::duration_cast<std::chrono::milliseconds>(kFirstBackoff);
    } catch (const std::exception& e) {
      std::unique_lock lock(mutex_);
      ++counts_.failures;
      if (!failing)
        FLUORO_LOG(warn, "PACS: " << base_ << target_ << " did not take " << q.path << " ("
                                  << e.what() << "); trying again, backing off to 60 s");
      failing = true;
      wake_.wait_for(lock, backoff, [&] { return stopping_; });
      backoff = std::min(2 * backoff,
                         std::chrono::duration_cast<std::chrono::milliseconds>(kLastBackoff));
      if (stopping_) break;
      continue;
    }
    std::lock_guard lock(mutex_);
    if (!queue_.empty() && queue_.front().path == q.path) {
      queue_.pop_front();
      counts_.queued_bytes -= q.bytes;
      counts_.queued = queue_.size();
      ::unlink(q.path.c_str());
    }
    if (stored) ++counts_.sent;
  }
  make_pending();  // what was handed over is on disk for the next start
}

PacsSender::Counts PacsSender::counts() const {
  std::lock_guard lock(mutex_);
  return counts_;
}

}  // namespace fluoro::server
