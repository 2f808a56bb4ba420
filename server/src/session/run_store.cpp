#include "run_store.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <stdexcept>

#include "../files.h"
#include "../log.h"
#include "../metrics.h"
#include "recorder.h"

namespace fluoro::server {
namespace fs = std::filesystem;

namespace {

std::string why(const std::string& path, int error) { return path + ": " + std::strerror(error); }

// All of `n` bytes at `offset`, or throws naming the file.
void write_all(int fd, const char* p, std::size_t n, off_t offset, const std::string& path) {
  while (n > 0) {
    const ssize_t w = ::pwrite(fd, p, n, offset);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) throw std::runtime_error(why(path, w < 0 ? errno : ENOSPC));
    p += w;
    n -= std::size_t(w);
    offset += w;
  }
}

bool digits(const std::string& s) {
  return !s.empty() && s.size() <= 6 &&
         std::all_of(s.begin(), s.end(), [](char c) { return c >= '0' && c <= '9'; });
}

}  // namespace

bool RunStore::valid_name(const std::string& s) {
  return !s.empty() && s.size() <= 100 && std::all_of(s.begin(), s.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' ||
           c == '-';
  });
}

RunStore::Spool::Spool(std::string path, int fd, std::size_t frame_bytes)
    : path_(std::move(path)), fd_(fd), frame_bytes_(frame_bytes) {}

RunStore::Spool::~Spool() {
  if (fd_ >= 0) ::close(fd_);
  if (!path_.empty()) ::unlink(path_.c_str());
}

void RunStore::Spool::write(std::uint32_t slot, const std::vector<std::uint16_t>& pixels) {
  if (pixels.size() * 2 != frame_bytes_) throw std::logic_error("a frame of another size");
  if (fd_ < 0) fd_ = ::open(path_.c_str(), O_WRONLY | O_NOFOLLOW | O_CLOEXEC);
  if (fd_ < 0) throw std::runtime_error(why(path_, errno));
  write_all(fd_, reinterpret_cast<const char*>(pixels.data()), frame_bytes_,
            off_t(slot) * off_t(frame_bytes_), path_);
}

void RunStore::Spool::release() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

int RunStore::Spool::open_for_reading() const {
  return ::open(path_.c_str(), O_RDONLY | O_NOFOLLOW | O_CLOEXEC);
}

std::vector<std::shared_ptr<const std::vector<std::uint16_t>>> RunStore::read_frames(
    int fd, const std::string& path, const std::vector<std::uint32_t>& slots,
    std::size_t frame_bytes) {
  if (fd < 0) throw std::runtime_error(why(path, errno));
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  std::vector<std::shared_ptr<const std::vector<std::uint16_t>>> out;
  out.reserve(slots.size());
  for (std::uint32_t slot : slots) {
    auto pixels = std::make_shared<std::vector<std::uint16_t>>(frame_bytes / 2);
    auto* p = reinterpret_cast<char*>(pixels->data());
    std::size_t n = frame_bytes;
    off_t at = off_t(slot) * off_t(frame_bytes);
    while (n > 0) {
      const ssize_t r = ::pread(fd, p, n, at);
      if (r < 0 && errno == EINTR) continue;
      if (r <= 0)
        throw std::runtime_error(r < 0 ? why(path, errno) : path + ": shorter than its frames");
      p += r;
      n -= std::size_t(r);
      at += r;
    }
    out.push_back(std::move(pixels));
  }
  return out;
}

RunStore::RunStore(const std::string& state_dir, std::shared_ptr<RecordingBudget> budget,
                   OnFile on_file)
    : dir_((fs::path(state_dir) / "runs").string()),
      budget_(std::move(budget)),
      on_file_(std::move(on_file)) {
  std::error_code ec;
  fs::create_directories(dir_, ec);
  if (ec) throw std::runtime_error("--state-dir: " + dir_ + ": " + ec.message());
  if (fs::symlink_status(dir_).type() != fs::file_type::directory)
    throw std::runtime_error("--state-dir: " + dir_ + " is not a folder (a link is refused)");
  scan();
  worker_ = std::thread([this] { work(); });
}

RunStore::~RunStore() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
    if (!jobs_.empty())
      FLUORO_LOG(info, dir_ << ": writing the " << jobs_.size() << " run(s) of ended sessions");
  }
  wake_.notify_all();
  worker_.join();
}

void RunStore::scan() {
  struct Found {
    fs::file_time_type time;
    Key key;
    File file;
  };
  std::vector<Found> found;
  std::size_t removed = 0;
  std::error_code ec;
  for (const fs::directory_entry& d : fs::directory_iterator(dir_, ec)) {
    const std::string name = d.path().filename().string();
    if (d.symlink_status().type() != fs::file_type::directory || !valid_name(name)) {
      FLUORO_LOG(warn, d.path().string() << ": not a session's runs (a folder named as a "
                                            "session id, not a link): left alone");
      continue;
    }
    std::error_code inner;
    for (const fs::directory_entry& f : fs::directory_iterator(d.path(), inner)) {
      const std::string file = f.path().filename().string();
      const std::string stem = f.path().stem().string(), ext = f.path().extension().string();
      const bool regular = f.symlink_status().type() == fs::file_type::regular;
      if (regular && (ext == ".spool" || ext == ".tmp")) {
        // A spool of a session never ended (the node was killed) or a file half written.
        std::error_code rm;
        fs::remove(f.path(), rm);
        ++removed;
        continue;
      }
      if (!regular || ext != ".dcm" || !digits(stem)) {
        FLUORO_LOG(warn, f.path().string() << ": not a recorded run (<number>.dcm, a file): "
                                              "left alone");
        continue;
      }
      std::error_code st;
      const auto bytes = std::int64_t(fs::file_size(f.path(), st));
      const auto time = fs::last_write_time(f.path(), st);
      if (st) continue;
      found.push_back({time, {name, std::stoi(stem)}, {f.path().string(), bytes, 0}});
    }
    std::error_code empty;
    if (fs::is_empty(d.path(), empty)) fs::remove(d.path(), empty);
  }
  if (ec) throw std::runtime_error("--state-dir: " + dir_ + ": " + ec.message());
  std::sort(found.begin(), found.end(), [](const Found& a, const Found& b) {
    return a.time != b.time ? a.time < b.time : a.key < b.key;
  });
  std::int64_t bytes = 0;
  for (Found& f : found) {
    f.file.age = next_age_++;
    bytes += f.file.bytes;
    by_age_[f.file.age] = f.key;
    files_[f.key] = std::move(f.file);
  }
  budget_->used += bytes;
  if (removed > 0)
    FLUORO_LOG(warn, dir_ << ": removed " << removed
                          << " spool(s) and partial file(s) of sessions that never ended (a node "
                             "stopped without ending them)");
  std::size_t evicted = 0;
  while (budget_->used.load() > budget_->cap && evict_oldest()) ++evicted;
  FLUORO_LOG(info, dir_ << ": " << files_.size() << " recorded run(s), "
                        << (budget_->used.load() >> 20) << " MiB of --max-recording-mib "
                        << (budget_->cap >> 20)
                        << (evicted ? ", " + std::to_string(evicted) + " oldest removed past it"
                                    : std::string()));
}

std::string RunStore::folder(const std::string& session) const {
  if (!valid_name(session)) throw std::invalid_argument("not a session id: " + session);
  std::string path = (fs::path(dir_) / session).string();
  if (::mkdir(path.c_str(), 0700) != 0 && errno != EEXIST)
    throw std::runtime_error(why(path, errno));
  struct stat st {};
  if (::lstat(path.c_str(), &st) != 0 || !S_ISDIR(st.st_mode))
    throw std::runtime_error(path + ": not a folder (a link is refused)");
  return path;
}

std::unique_ptr<RunStore::Spool> RunStore::spool(const std::string& session, int run,
                                                 std::size_t frame_bytes) {
  const std::string path = folder(session) + "/" + std::to_string(run) + ".spool";
  const int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0600);
  if (fd < 0) throw std::runtime_error(why(path, errno));
  return std::make_unique<Spool>(path, fd, frame_bytes);
}

void RunStore::finish(const std::string& session, dicom::Run run, std::vector<std::uint32_t> slots,
                      std::unique_ptr<Spool> spool, std::int64_t bytes) {
  spool->release();
  {
    std::lock_guard lock(mutex_);
    writing_.insert({session, run.series_number});
    jobs_.push_back({session, std::move(run), std::move(slots), std::move(spool), bytes});
  }
  wake_.notify_one();
}

void RunStore::work() {
  for (;;) {
    Job job;
    {
      std::unique_lock lock(mutex_);
      wake_.wait(lock, [&] { return stopping_ || !jobs_.empty(); });
      if (jobs_.empty()) return;
      job = std::move(jobs_.front());
      jobs_.pop_front();
    }
    const Key key{job.session, job.run.series_number};
    try {
      write(job);
    } catch (const std::exception& e) {
      std::lock_guard lock(mutex_);
      ++write_errors_;
      FLUORO_LOG(error, "session " << job.session << ": run " << key.second
                                   << " not kept on disk: " << e.what());
    }
    budget_->give(job.bytes);  // the spool's
    job.spool.reset();         // and the spool gone
    std::lock_guard lock(mutex_);
    writing_.erase(key);
  }
}

void RunStore::write(Job& job) {
  const int number = job.run.series_number;
  job.run.software_version = std::string("fluorod ") + build_version();
  const auto pixels = read_frames(job.spool->open_for_reading(), job.spool->path(), job.slots,
                                  job.spool->frame_bytes());
  for (std::size_t k = 0; k < pixels.size(); ++k) job.run.frames[k].pixels = pixels[k];
  const std::string bytes = dicom::write_run(job.run);
  job.run = {};  // the frames are in `bytes` now
  const std::string path = folder(job.session) + "/" + std::to_string(number) + ".dcm";
  write_whole(path, bytes);  // a crash leaves no half run
  const auto size = std::int64_t(bytes.size());
  budget_->used += size;  // past the cap by at most its header: the spool's bytes held its frames
  {
    std::lock_guard lock(mutex_);
    const Key key{job.session, number};
    if (const auto old = files_.find(key); old != files_.end()) {  // never: session ids are new
      budget_->give(old->second.bytes);
      by_age_.erase(old->second.age);
    }
    files_[key] = {path, size, next_age_};
    by_age_[next_age_++] = key;
  }
  if (on_file_) on_file_(job.session, number, path);
}

void RunStore::ending(const std::string& session) {
  std::lock_guard lock(mutex_);
  ending_.insert(session);
}

void RunStore::ended(const std::string& session) {
  std::lock_guard lock(mutex_);
  ending_.erase(session);
}

RunStore::Has RunStore::has(const std::string& session, int run, std::string* path) const {
  std::lock_guard lock(mutex_);
  if (writing_.count({session, run})) return Has::writing;
  const auto it = files_.find({session, run});
  if (it == files_.end()) return ending_.count(session) ? Has::writing : Has::none;
  if (path) *path = it->second.path;
  return Has::file;
}

bool RunStore::evict_oldest() {
  std::lock_guard lock(mutex_);
  if (by_age_.empty()) return false;
  const Key key = by_age_.begin()->second;
  by_age_.erase(by_age_.begin());
  const File f = files_.at(key);
  files_.erase(key);
  ::unlink(f.path.c_str());
  ::rmdir(fs::path(f.path).parent_path().c_str());  // an ended session's: gone with its last run
  budget_->give(f.bytes);
  FLUORO_LOG(info, f.path << ": removed, the oldest recorded run, for --max-recording-mib");
  return true;
}

std::uint64_t RunStore::write_errors() const {
  std::lock_guard lock(mutex_);
  return write_errors_;
}

void RunStore::count_write_error() {
  std::lock_guard lock(mutex_);
  ++write_errors_;
}

std::size_t RunStore::files() const {
  std::lock_guard lock(mutex_);
  return files_.size();
}

}  // namespace fluoro::server
