// The volume registry (volumes.h): its entries, the loader thread, the GPU upload and eviction.
// Paths, label files, uploads and the checks before a read are volume_files.cpp's.
// Sections:
//   Helpers ................ sizes (estimate_bytes)
//   Lifetime and loader .... loader thread and queue (~Lease, VolumeRegistry, stop, enqueue)
//   Built-in phantom ....... the pinned thorax volume (add_phantom)
//   Read and GPU upload .... slabs, LRU eviction (read_and_upload, reserve)
//   Entries and leases ..... (drop, list, find, remove, acquire, grow_vessels, release, gpu_bytes)
#include "volumes.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <numbers>
#include <regex>

#include <nlohmann/json.hpp>

#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/volume_io.h"
#include "log.h"
#include "metrics.h"
#include "render_service.h"
#include "server.h"
#include "volumes_detail.h"

namespace fluoro::server {
namespace fs = std::filesystem;
using detail::ends_with;
using detail::inside;
using detail::mib;

namespace {

// ---- Helpers ----
constexpr std::size_t kUploadStepBytes = std::size_t(4) << 20;  // per render-thread step
constexpr std::size_t kMaxQueuedLoads = 4;                      // reads waiting for the loader

// GPU bytes a volume will take: 2 per voxel plus the 8^3 brick grid (Renderer::add_volume).
std::size_t estimate_bytes(const Volume& v) {
  const glm::ivec3 b = (v.grid.dims + 7) / 8;
  return v.gpu_bytes() + std::size_t(b.x) * b.y * b.z;
}

}  // namespace

// ---- Lifetime and loader ----
VolumeRegistry::Lease::~Lease() { registry_->release(entry_->id); }

VolumeRegistry::VolumeRegistry(RenderService& render, Metrics& metrics,
                               const std::string& data_root, std::size_t budget)
    : render_(render), metrics_(metrics), budget_(budget) {
  std::error_code ec;
  root_ = fs::canonical(data_root, ec);
  if (ec || !fs::is_directory(root_)) {
    FLUORO_LOG(warn, "data root '"
                         << data_root
                         << "' is not a folder: only uploads and the phantom can be loaded");
    root_.clear();
  }
  // A private folder (0700, a fresh random name): no other local user can place or read an
  // upload there, nor swap a file for a link.
  std::string tmpl = (fs::temp_directory_path() / "fluorod-uploads-XXXXXX").string();
  if (!::mkdtemp(tmpl.data()))
    throw std::runtime_error("cannot create a private upload folder in " +
                             fs::temp_directory_path().string());
  upload_dir_ = tmpl;
  loader_ = std::thread([this] {
    for (;;) {
      std::function<void()> job;
      {
        std::unique_lock lock(jobs_mutex_);
        jobs_cv_.wait(lock, [&] { return stop_ || !jobs_.empty(); });
        if (stop_) return;
        job = std::move(jobs_.front());
        jobs_.pop_front();
      }
      try {
        job();  // jobs answer their own errors; this is the last guard of the loader thread
      } catch (const std::exception& e) {
        FLUORO_LOG(error, "volume loader: " << protocol::printable(e.what(), 400));
      } catch (...) {
        FLUORO_LOG(error, "volume loader: unknown exception");
      }
    }
  });
}

VolumeRegistry::~VolumeRegistry() {
  stop();
  std::error_code ec;
  fs::remove_all(upload_dir_, ec);
}

void VolumeRegistry::stop() {
  {
    std::lock_guard lock(jobs_mutex_);
    stop_ = true;
  }
  jobs_cv_.notify_all();
  if (loader_.joinable()) loader_.join();
}

void VolumeRegistry::enqueue(std::function<void()> job) {
  {
    std::lock_guard lock(jobs_mutex_);
    if (jobs_.size() >= kMaxQueuedLoads)
      throw ApiError(
          ErrorCode::busy, "",
          std::to_string(jobs_.size()) + " volume loads are waiting already; try again shortly");
    jobs_.push_back(std::move(job));
  }
  jobs_cv_.notify_one();
}

// ---- Built-in phantom ----
void VolumeRegistry::add_phantom(glm::ivec3 dims) {
  const Phantom ph = Phantom::thorax();
  auto v = std::make_shared<Volume>(ph.voxelize(Phantom::grid(dims, glm::dvec3(0.0))));
  v->name = "phantom";
  auto e = std::make_shared<VolumeEntry>();
  e->id = "phantom";
  e->name = "built-in thorax phantom";
  e->source = "built-in";
  e->pinned = true;
  for (const Shape& s : ph.shapes())
    if (s.label > 0 && std::find(e->labels.begin(), e->labels.end(), s.label) == e->labels.end()) {
      e->labels.push_back(s.label);
      e->label_names[s.label] = s.name;
    }
  std::sort(e->labels.begin(), e->labels.end());
  auto map = std::make_shared<VesselMap>();
  map->grid = v->grid;
  map->label = ph.voxelize_labels(v->grid);
  e->vessels = map;
  e->axes = std::make_shared<const std::vector<sim::VesselAxis>>(sim::vessel_axes(*map));
  e->hu_range = v->hu_range();
  e->lungs = ph.respiratory_anatomy();
  e->heart = ph.cardiac_anatomy();
  e->volume = v;
  e->gl_id = render_.call([v](Renderer& r) { return r.add_volume(v); });
  e->gpu_bytes = render_.call([id = e->gl_id](Renderer& r) { return r.gpu_bytes(id); });
  e->ready = true;
  std::lock_guard lock(mutex_);
  used_ += e->gpu_bytes;
  entries_[e->id] = e;
  metrics_.volumes_loaded++;
}

// ---- Read and GPU upload ----
void VolumeRegistry::read_and_upload(const std::shared_ptr<VolumeEntry>& e,
                                     std::function<Volume()> read, Done done) {
  enqueue([this, e, read = std::move(read), done = std::move(done)]() mutable {
    auto v = std::make_shared<Volume>();
    try {
      *v = read();
      read = nullptr;  // an upload's file goes with the reader
      v->grid.validate();
      const auto range = v->hu_range();
      {
        std::lock_guard lock(mutex_);
        e->hu_range = range;
        e->volume = v;
        e->gpu_bytes = estimate_bytes(*v);
      }
      reserve(*e);
    } catch (const ApiError& err) {
      drop(e->id);
      return done(err);
    } catch (const std::exception& err) {  // ITK/GDCM: corrupt, truncated or not a volume
      drop(e->id);
      return done(ApiError(ErrorCode::unprocessable, e->source == "upload" ? "body" : "path",
                           relative(err.what())));
    }
    FLUORO_LOG(info, "volume " << e->id << " read: " << v->grid.dims.x << "x" << v->grid.dims.y
                               << "x" << v->grid.dims.z << ", uploading " << mib(e->gpu_bytes));
    // The upload runs a slab at a time between frames (render_service.h).
    render_.submit_background([this, e, done](Renderer& r) {
      try {
        if (e->gl_id < 0) {
          const auto t = std::chrono::steady_clock::now();
          const int id = r.begin_volume(e->volume);
          const double ms =
              std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t)
                  .count();
          FLUORO_LOG(debug, "volume " << e->id << " texture allocated in " << ms << " ms");
          std::lock_guard lock(mutex_);
          e->gl_id = id;
          return false;  // the first slab in the next step: one GL call per step
        }
        const auto t = std::chrono::steady_clock::now();
        const bool complete = r.upload_step(e->gl_id, kUploadStepBytes);
        const double step_ms =
            std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
        FLUORO_LOG(debug, "volume " << e->id << " upload step " << step_ms << " ms");
        if (!complete) return false;
        const std::size_t bytes = r.gpu_bytes(e->gl_id);
        VolumeEntry copy;
        {
          std::lock_guard lock(mutex_);
          used_ = used_ - e->gpu_bytes + bytes;
          e->gpu_bytes = bytes;
          e->ready = true;
          e->last_used = ++clock_;
          copy = *e;
        }
        metrics_.volumes_loaded++;
        FLUORO_EVENT(info, "volume_ready", {},
                     "volume " << e->id << " ready (" << mib(bytes) << " on the GPU)");
        done(Loaded{copy, false});
      } catch (const std::exception& err) {  // over the GPU's texture limits or memory
        if (e->gl_id >= 0) r.remove_volume(e->gl_id);
        {
          std::lock_guard lock(mutex_);
          used_ -= e->gpu_bytes;
        }
        drop(e->id);
        done(ApiError(ErrorCode::gpu_budget, "", relative(err.what())));
      }
      return true;
    });
  });
}

void VolumeRegistry::reserve(VolumeEntry& e) {
  std::lock_guard lock(mutex_);
  const std::size_t need = e.gpu_bytes;
  if (need > budget_)
    throw ApiError(ErrorCode::gpu_budget, "",
                   e.name + " needs " + mib(need) +
                       " of GPU memory, more than the whole budget of " + mib(budget_));
  while (used_ + need > budget_) {
    std::shared_ptr<VolumeEntry> lru;
    for (const auto& [id, o] : entries_)
      if (o->ready && o->users == 0 && !o->pinned && (!lru || o->last_used < lru->last_used))
        lru = o;
    if (!lru)
      throw ApiError(ErrorCode::gpu_budget, "",
                     e.name + " needs " + mib(need) + " of GPU memory; " + mib(used_) + " of the " +
                         mib(budget_) + " budget are held by volumes in use");
    used_ -= lru->gpu_bytes;
    evicted_[lru->id] = "volume " + lru->id + " (" + lru->name + ") was evicted to make room for " +
                        e.name + "; load it again";
    FLUORO_LOG(info,
               "evicting volume " << lru->id << " (" << mib(lru->gpu_bytes) << ") for " << e.name);
    render_.submit_frame([gl = lru->gl_id](Renderer& r) { r.remove_volume(gl); });
    entries_.erase(lru->id);
    metrics_.volumes_evicted++;
  }
  used_ += need;
}

// ---- Entries and leases ----
void VolumeRegistry::drop(const std::string& id) {
  std::lock_guard lock(mutex_);
  entries_.erase(id);
}

std::vector<VolumeEntry> VolumeRegistry::list() const {
  std::lock_guard lock(mutex_);
  std::vector<VolumeEntry> out;
  for (const auto& [id, e] : entries_) out.push_back(*e);
  return out;
}

std::optional<VolumeEntry> VolumeRegistry::find(const std::string& id) const {
  std::lock_guard lock(mutex_);
  auto it = entries_.find(id);
  if (it == entries_.end()) return std::nullopt;
  return *it->second;
}

void VolumeRegistry::remove(const std::string& id) {
  std::lock_guard lock(mutex_);
  auto it = entries_.find(id);
  if (it == entries_.end()) throw ApiError(ErrorCode::not_found, "id", "no volume '" + id + "'");
  const auto& e = it->second;
  if (!e->ready) throw ApiError(ErrorCode::conflict, "id", "volume '" + id + "' is still loading");
  if (e->users > 0)
    throw ApiError(ErrorCode::conflict, "id",
                   "volume '" + id + "' is in use by " + std::to_string(e->users) + " session(s)");
  used_ -= e->gpu_bytes;
  render_.submit_frame([gl = e->gl_id](Renderer& r) { r.remove_volume(gl); });
  entries_.erase(it);
}

std::shared_ptr<VolumeRegistry::Lease> VolumeRegistry::acquire(const std::string& id) {
  std::lock_guard lock(mutex_);
  auto it = entries_.find(id);
  if (it == entries_.end()) {
    if (auto ev = evicted_.find(id); ev != evicted_.end())
      throw ApiError(ErrorCode::not_found, "volume", ev->second);
    throw ApiError(ErrorCode::not_found, "volume", "no volume '" + id + "'");
  }
  if (!it->second->ready)
    throw ApiError(ErrorCode::conflict, "volume", "volume '" + id + "' is still loading");
  it->second->users++;
  it->second->last_used = ++clock_;
  return std::make_shared<Lease>(shared_from_this(), it->second);
}

VolumeEntry VolumeRegistry::grow_vessels(const std::string& id, glm::dvec3 seed, double lo,
                                         double hi) {
  auto check = [&]() -> std::shared_ptr<VolumeEntry> {  // under mutex_
    auto it = entries_.find(id);
    if (it == entries_.end()) throw ApiError(ErrorCode::not_found, "id", "no volume '" + id + "'");
    const auto& e = it->second;
    if (!e->ready)
      throw ApiError(ErrorCode::conflict, "id", "volume '" + id + "' is still loading");
    if (e->vessels)
      throw ApiError(ErrorCode::conflict, "id", "volume '" + id + "' has a vessel map already");
    if (e->users > 0)
      throw ApiError(ErrorCode::conflict, "id",
                     "volume '" + id + "' is in use by " + std::to_string(e->users) +
                         " session(s): grow its vessels first");
    return e;
  };
  std::shared_ptr<const Volume> v;
  {
    std::lock_guard lock(mutex_);
    v = check()->volume;
  }
  std::shared_ptr<VesselMap> map;
  try {  // outside the lock: a flood fill over a large CT takes a moment
    map = std::make_shared<VesselMap>(fluoro::grow_vessels(*v, seed, lo, hi));
  } catch (const InvalidSetting& e) {
    throw ApiError(ErrorCode::bad_request, e.field(), e.reason());
  }
  auto axes = std::make_shared<const std::vector<sim::VesselAxis>>(sim::vessel_axes(*map));
  std::lock_guard lock(mutex_);
  auto e = check();
  e->vessels = map;
  e->axes = axes;
  e->labels = {1};
  return *e;
}

void VolumeRegistry::release(const std::string& id) {
  std::lock_guard lock(mutex_);
  if (auto it = entries_.find(id); it != entries_.end()) {
    it->second->users--;
    it->second->last_used = ++clock_;
  }
}

std::size_t VolumeRegistry::gpu_bytes() const {
  std::lock_guard lock(mutex_);
  return used_;
}

}  // namespace fluoro::server
