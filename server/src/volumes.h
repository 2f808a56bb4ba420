// The volumes fluorod holds: read from files under the data root (or uploaded) on a loader
// thread, uploaded to the GPU in steps on the render thread, shared by every session that uses
// them (a Lease each), and evicted least-recently-used when a new volume needs their GPU bytes.
#pragma once

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <variant>
#include <vector>

#include "errors.h"
#include "fluoro/renderer/contrast.h"
#include "fluoro/renderer/motion.h"
#include "fluoro/renderer/volume.h"
#include "fluoro/sim/vessels.h"

namespace fluoro::server {

class RenderService;
struct Metrics;
struct UploadFile;  // server.h

struct VolumeEntry {
  std::string id, name, source;  // source: path under the data root, "upload" or "built-in"
  std::shared_ptr<const Volume> volume;
  std::vector<int> labels;                   // vessel labels contrast can fill (phantom: 1..10)
  std::map<int, std::string> label_names;    // the vessels' names, where known (the phantom's)
  std::shared_ptr<const VesselMap> vessels;  // the label map given with a CT (null: none)
  // Its labels' axes, computed once when the map is set (null with it).
  std::shared_ptr<const std::vector<sim::VesselAxis>> axes;
  std::array<std::int16_t, 2> hu_range{};
  // Where breathing and the heartbeat act (motion.h), where known (the phantom's); a session
  // on another volume gives them.
  std::optional<RespiratoryAnatomy> lungs;
  std::optional<CardiacAnatomy> heart;
  int gl_id = -1;             // the Renderer's id, once the upload has begun
  std::size_t gpu_bytes = 0;  // reserved while loading, measured once ready
  bool ready = false;
  bool pinned = false;          // the built-in phantom is never evicted
  int users = 0;                // sessions holding a lease
  std::uint64_t last_used = 0;  // LRU clock
};

class VolumeRegistry : public std::enable_shared_from_this<VolumeRegistry> {
 public:
  // A session's hold on a volume: it cannot be evicted or deleted while a lease lives.
  class Lease {
   public:
    Lease(std::shared_ptr<VolumeRegistry> r, std::shared_ptr<VolumeEntry> e)
        : registry_(std::move(r)), entry_(std::move(e)) {}
    ~Lease();
    const VolumeEntry& entry() const { return *entry_; }

   private:
    std::shared_ptr<VolumeRegistry> registry_;  // a lease may outlive the server's own reference
    std::shared_ptr<VolumeEntry> entry_;
  };

  // The entry (a copy, taken when the load finished), and whether it was loaded before.
  struct Loaded {
    VolumeEntry entry;
    bool existing = false;
  };
  using Result = std::variant<Loaded, ApiError>;
  using Done = std::function<void(Result)>;  // called on the loader or the render thread

  // Owned by a shared_ptr (leases keep it alive).
  VolumeRegistry(RenderService& render, Metrics& metrics, const std::string& data_root,
                 std::size_t budget_bytes);
  ~VolumeRegistry();
  void stop();  // ends the loader thread (a read under way finishes first); idempotent

  // The built-in phantom, voxelised and uploaded before the server listens.
  void add_phantom(glm::ivec3 dims);

  // A path relative to the data root (or absolute inside it), symlinks resolved. Throws
  // ApiError: forbidden outside the root, not_found when missing.
  std::filesystem::path resolve(const std::string& path) const;

  // Loads a volume file or DICOM folder under the data root; done gets the entry or the error.
  // A path already loaded (same series and labels) answers with the entry it has. `labels`, when
  // given, is a label volume (NIfTI, NRRD, MHA) on the CT's grid: its non-zero values are the
  // vessels an injection may name. A label volume on another grid is refused (field "labels").
  void load(const std::string& path, const std::string& series, const std::string& name,
            const std::string& labels, Done done);
  // Loads an uploaded file (its name gives the format: .nii, .nii.gz, .nrrd, .mha), streamed
  // to disk by new_upload_file. Its voxels must be inline: a header naming another file is
  // refused. The file is removed once read (or refused).
  void load_upload(const std::shared_ptr<UploadFile>& file, const std::string& filename,
                   const std::string& name, Done done);
  // A new file in the private upload folder (mkdtemp, 0700), opened O_CREAT|O_EXCL|O_NOFOLLOW;
  // fd is the caller's to close. Throws ApiError internal when it cannot be made.
  std::shared_ptr<UploadFile> new_upload_file(int& fd);
  // Refused before any voxel is read: more voxels than this, or an axis over the GPU's limit.
  void set_limits(std::size_t max_voxels);

  std::vector<VolumeEntry> list() const;  // copies, in id order
  std::optional<VolumeEntry> find(const std::string& id) const;
  // Throws ApiError: not_found, conflict (in use or loading).
  void remove(const std::string& id);
  // Throws ApiError not_found (or a hint that the volume was evicted) or conflict (loading).
  std::shared_ptr<Lease> acquire(const std::string& id);
  // Vessels grown from a seed inside a HU window (contrast.h grow_vessels) become the volume's
  // label map, label 1. Throws ApiError: not_found; conflict when it has a map already or
  // sessions use it (they keep the map they started with); bad_request naming the field.
  VolumeEntry grow_vessels(const std::string& id, glm::dvec3 seed_lps, double hu_min,
                           double hu_max);

  std::size_t gpu_bytes() const;  // held and reserved
  std::size_t budget() const { return budget_; }
  const std::filesystem::path& data_root() const { return root_; }

  // What an operator may load from the data root: volume files (.nii, .nii.gz, .nrrd, .nhdr,
  // .mha, .mhd) and folders holding .dcm files, as paths relative to the root, sorted. Four
  // folders deep at most, 10000 entries looked at, 500 listed; symbolic links are neither
  // listed nor followed.
  struct RootFile {
    std::string path, kind;  // kind: "volume" or "dicom"
    std::uintmax_t bytes = 0;
    int files = 1;  // a DICOM folder's .dcm files
  };
  struct RootListing {
    std::vector<RootFile> files;
    bool truncated = false;  // a limit was reached
  };
  RootListing root_files() const;

 private:
  // The names file beside a label volume (`seg.nii.gz` -> `seg.names.json`: {"1": "aorta",
  // ...}), or none. Throws ApiError (unprocessable, field "labels") naming what is wrong: a
  // file outside the root or not regular, over 64 KiB, not a JSON object, a key that is not
  // one of the volume's labels (`seen`), a name that is empty, over 64 bytes, not UTF-8 or
  // holds control characters.
  std::map<int, std::string> label_names_beside(const std::filesystem::path& labels,
                                                const std::vector<bool>& seen) const;
  void release(const std::string& id);
  void enqueue(std::function<void()> job);
  void read_and_upload(const std::shared_ptr<VolumeEntry>& e, std::function<Volume()> read,
                       Done done);
  // The header's checks, before ITK reads a voxel: data files (inside the root when
  // `in_root`, else none at all), only regular files, the voxel, axis and GPU limits. Throws
  // ApiError.
  void check_before_read(const std::filesystem::path& file, bool in_root,
                         const std::string& field) const;
  std::string relative(std::string message) const;  // absolute server paths out of a message
  void reserve(VolumeEntry& e);  // evicts LRU unused volumes; throws ApiError gpu_budget
  void drop(const std::string& id);

  RenderService& render_;
  Metrics& metrics_;
  std::filesystem::path root_;
  std::size_t budget_;
  std::filesystem::path upload_dir_;
  std::size_t max_voxels_ = std::size_t(1) << 28;
  int max_axis_ = 2048;
  std::atomic<std::uint64_t> next_upload_{0};

  // The entries and the budget: io threads (routes, leases), the loader and the render thread
  // (uploads) meet here. Never held across a read or a GL call; an eviction queues its GL
  // removal under it (lock order: this, then RenderService's queue).
  mutable std::mutex mutex_;
  std::map<std::string, std::shared_ptr<VolumeEntry>> entries_;
  std::map<std::string, std::string> evicted_;  // id -> why, for a clear error later
  std::size_t used_ = 0;
  std::uint64_t clock_ = 0;
  int next_id_ = 1;

  std::mutex jobs_mutex_;  // the loader queue: io threads push, loader_ pops (a leaf lock)
  std::condition_variable jobs_cv_;
  std::deque<std::function<void()>> jobs_;
  bool stop_ = false;
  std::thread loader_;
};

}  // namespace fluoro::server
