// The volume registry's files (volumes.h): paths under the data root, label volumes and their
// names, the data root's listing, uploads, and the header checks made before ITK reads a voxel.
// The entries, the loader thread and the GPU upload are volumes.cpp's.
// Sections:
//   Loading by path ........ paths, label volumes (resolve, check_same_grid, load, root_files,
//                            label_names_beside)
//   Upload files, limits ... scrubbed error text (new_upload_file, set_limits, relative)
//   Checks before a read ... links, data files, voxel and GPU limits (check_before_read)
//   Uploads ................ an uploaded file, typed by its name (load_upload)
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

// ---- Loading by path ----
fs::path VolumeRegistry::resolve(const std::string& path) const {
  if (path.empty()) throw ApiError(ErrorCode::bad_request, "path", "missing");
  if (root_.empty())
    throw ApiError(ErrorCode::forbidden, "path",
                   "this server has no data root (--data-root is not a folder)");
  const fs::path given(path);
  std::error_code ec;
  fs::path full = fs::weakly_canonical(given.is_absolute() ? given : root_ / given, ec);
  const std::string shown = protocol::printable(path);
  if (ec)
    throw ApiError(ErrorCode::forbidden, "path",
                   "'" + shown + "' cannot be resolved: " + ec.message());
  // Symlinks and ".." are resolved first, so neither can lead outside the root.
  if (!inside(root_, full))
    throw ApiError(ErrorCode::forbidden, "path", "'" + shown + "' is outside the data root");
  const auto st = fs::status(full, ec);
  if (ec || !fs::exists(st))
    throw ApiError(ErrorCode::not_found, "path",
                   "'" + shown + "': no such file or folder under the data root");
  // A FIFO or a device would block the loader or never end: only files and folders.
  if (!fs::is_regular_file(st) && !fs::is_directory(st))
    throw ApiError(ErrorCode::forbidden, "path", "'" + shown + "' is not a regular file or folder");
  return full;
}

namespace {

// A label volume must lie on the CT's grid voxel for voxel. Throws ApiError (field "labels").
void check_same_grid(const VolumeGrid& ct, const VolumeGrid& lab) {
  auto dims = [](const VolumeGrid& g) {
    return std::to_string(g.dims.x) + "x" + std::to_string(g.dims.y) + "x" +
           std::to_string(g.dims.z);
  };
  std::string why;
  if (ct.dims != lab.dims) why = "dims " + dims(lab) + " are not the CT's " + dims(ct);
  for (int a = 0; a < 3 && why.empty(); ++a) {
    if (std::abs(ct.spacing[a] - lab.spacing[a]) > 1e-4 * ct.spacing[a])
      why = "its spacing differs from the CT's";
    else if (std::abs(ct.origin[a] - lab.origin[a]) > 1e-3)
      why = "its origin differs from the CT's";
    for (int b = 0; b < 3 && why.empty(); ++b)
      if (std::abs(ct.direction[a][b] - lab.direction[a][b]) > 1e-6)
        why = "its direction differs from the CT's";
  }
  if (!why.empty())
    throw ApiError(ErrorCode::unprocessable, "labels",
                   "the label volume does not match the CT: " + why);
}

}  // namespace

void VolumeRegistry::load(const std::string& path, const std::string& series,
                          const std::string& name, const std::string& labels, Done done) {
  const fs::path full = resolve(path);
  fs::path labels_full;
  if (!labels.empty()) {
    try {
      labels_full = resolve(labels);
    } catch (const ApiError& e) {
      throw ApiError(e.code(), "labels", e.what());
    }
  }
  if (!labels_full.empty() && fs::is_directory(labels_full))
    throw ApiError(ErrorCode::bad_request, "labels",
                   "a label volume is one file (NIfTI, NRRD or MetaImage)");
  const std::string source =
      fs::relative(full, root_).string() + (series.empty() ? "" : "#" + series) +
      (labels.empty() ? "" : " + labels " + fs::relative(labels_full, root_).string());
  auto e = std::make_shared<VolumeEntry>();
  {
    std::lock_guard lock(mutex_);
    for (const auto& [id, other] : entries_) {
      if (other->source != source) continue;
      if (!other->ready)
        throw ApiError(ErrorCode::conflict, "path",
                       "'" + path + "' is being loaded already, as " + id);
      other->last_used = ++clock_;
      done(Loaded{*other, true});
      return;
    }
    e->id = "v" + std::to_string(next_id_++);
    e->source = source;
    e->name = name.empty() ? full.filename().string() : name;
    entries_[e->id] = e;
  }
  read_and_upload(
      e,
      [this, e, full, series, labels_full] {
        check_before_read(full, true, "path");
        Volume ct = load_volume(full.string(), series);
        if (labels_full.empty()) return ct;
        Volume lab;
        check_before_read(labels_full, true, "labels");
        try {
          lab = load_volume(labels_full.string());
        } catch (const std::exception& err) {
          throw ApiError(ErrorCode::unprocessable, "labels", relative(err.what()));
        }
        check_same_grid(ct.grid, lab.grid);
        auto map = std::make_shared<VesselMap>();
        map->grid = lab.grid;
        map->label.resize(lab.hu.size());
        std::vector<bool> seen(256, false);
        for (std::size_t k = 0; k < lab.hu.size(); ++k) {
          const int v = lab.hu[k];
          if (v < 0 || v > 255)
            throw ApiError(ErrorCode::unprocessable, "labels",
                           "label values must be 0..255 (found " + std::to_string(v) + ")");
          map->label[k] = std::uint8_t(v);
          seen[std::size_t(v)] = true;
        }
        auto axes = std::make_shared<const std::vector<sim::VesselAxis>>(sim::vessel_axes(*map));
        std::map<int, std::string> names = label_names_beside(labels_full, seen);
        std::lock_guard lock(mutex_);
        e->vessels = map;
        e->axes = axes;
        e->label_names = std::move(names);
        for (int l = 1; l < 256; ++l)
          if (seen[std::size_t(l)]) e->labels.push_back(l);
        return ct;
      },
      std::move(done));
}

VolumeRegistry::RootListing VolumeRegistry::root_files() const {
  RootListing out;
  if (root_.empty())
    throw ApiError(ErrorCode::forbidden, "",
                   "this server has no data root (--data-root is not a folder)");
  constexpr int kMaxDepth = 4, kMaxSeen = 10000;
  constexpr std::size_t kMaxListed = 500;
  std::map<std::string, RootFile> dicom;  // folder -> its .dcm files
  std::error_code ec;
  int seen = 0;
  auto lower = [](std::string x) {
    for (char& c : x) c = char(std::tolower(static_cast<unsigned char>(c)));
    return x;
  };
  for (auto it = fs::recursive_directory_iterator(
           root_, fs::directory_options::skip_permission_denied, ec);
       !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    if (++seen > kMaxSeen) {
      out.truncated = true;
      break;
    }
    const fs::file_status st = it->symlink_status(ec);
    if (ec) break;
    if (fs::is_directory(st) && it.depth() + 1 >= kMaxDepth) it.disable_recursion_pending();
    if (!fs::is_regular_file(st)) continue;  // links, devices, FIFOs and folders themselves
    const std::string name = lower(it->path().filename().string());
    const std::string rel = fs::relative(it->path(), root_, ec).string();
    if (ec || protocol::printable(rel, 1000) != rel) continue;  // a name no client could echo
    if (ends_with(name, ".dcm")) {
      const std::string folder = fs::relative(it->path().parent_path(), root_, ec).string();
      RootFile& f = dicom[folder];
      if (f.path.empty()) f = {folder, "dicom", 0, 0};
      f.files++;
      f.bytes += it->file_size(ec);
      continue;
    }
    if (ends_with(name, ".names.json")) continue;
    for (const char* ext : {".nii.gz", ".nii", ".nrrd", ".nhdr", ".mha", ".mhd"})
      if (ends_with(name, ext)) {
        out.files.push_back({rel, "volume", it->file_size(ec), 1});
        break;
      }
  }
  for (auto& [folder, f] : dicom)
    if (folder != "." && protocol::printable(folder, 1000) == folder) out.files.push_back(f);
  std::sort(out.files.begin(), out.files.end(),
            [](const RootFile& a, const RootFile& b) { return a.path < b.path; });
  if (out.files.size() > kMaxListed) {
    out.files.resize(kMaxListed);
    out.truncated = true;
  }
  return out;
}

std::map<int, std::string> VolumeRegistry::label_names_beside(const fs::path& labels,
                                                              const std::vector<bool>& seen) const {
  std::string stem = labels.filename().string();
  for (const char* ext : {".nii.gz", ".nii", ".nrrd", ".nhdr", ".mha", ".mhd"})
    if (ends_with(stem, ext)) {
      stem.resize(stem.size() - std::strlen(ext));
      break;
    }
  const fs::path file = labels.parent_path() / (stem + ".names.json");
  std::error_code ec;
  if (!fs::exists(fs::symlink_status(file, ec))) return {};
  // Lexically: fs::relative would follow a link and name where it leads.
  const std::string shown = protocol::printable(file.lexically_relative(root_).string());
  const auto refuse = [&](const std::string& why) {
    return ApiError(ErrorCode::unprocessable, "labels", shown + ": " + why);
  };
  const fs::path full = fs::weakly_canonical(file, ec);
  if (ec || !inside(root_, full)) throw refuse("the names file leads outside the data root");
  if (!fs::is_regular_file(full, ec)) throw refuse("the names file is not a regular file");
  constexpr std::uintmax_t kMaxBytes = std::uintmax_t{64} << 10;
  const auto size = fs::file_size(full, ec);
  if (ec || size > kMaxBytes) throw refuse("a names file is at most 64 KiB");
  std::ifstream in(full, std::ios::binary);
  std::string text(std::size_t(size), '\0');
  if (!in.read(text.data(), std::streamsize(size))) throw refuse("cannot read it");
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, false);  // not UTF-8: refused too
  if (j.is_discarded() || !j.is_object())
    throw refuse(R"(expected a JSON object of label names, {"1": "aorta", ...})");
  std::map<int, std::string> names;
  for (const auto& [key, value] : j.items()) {
    const bool digits =
        !key.empty() && key.size() <= 3 &&
        std::all_of(key.begin(), key.end(), [](char c) { return c >= '0' && c <= '9'; });
    const int label = digits ? std::stoi(key) : 0;
    if (label < 1 || label > 255 || !seen[std::size_t(label)])
      throw refuse("'" + protocol::printable(key, 40) +
                   "' is not one of the label volume's labels");
    if (!value.is_string()) throw refuse("the name of label " + key + " must be a string");
    const std::string name = value.get<std::string>();
    if (name.empty() || name.size() > 64 || protocol::printable(name, 64) != name)
      throw refuse("the name of label " + key +
                   " must be 1 to 64 bytes of printable UTF-8 (no control characters)");
    names[label] = name;
  }
  return names;
}

// ---- Upload files, limits ----
std::shared_ptr<UploadFile> VolumeRegistry::new_upload_file(int& fd) {
  auto f = std::make_shared<UploadFile>();
  f->path = upload_dir_ / ("upload-" + std::to_string(next_upload_++) + ".part");
  fd = ::open(f->path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0600);
  if (fd < 0) {
    f->path.clear();  // not ours: nothing to remove
    throw ApiError(ErrorCode::internal, "",
                   std::string("cannot store an upload: ") + std::strerror(errno));
  }
  return f;
}

void VolumeRegistry::set_limits(std::size_t max_voxels) {
  max_voxels_ = max_voxels;
  max_axis_ = render_.call([](Renderer& r) { return r.max_texture_3d(); });
}

std::string VolumeRegistry::relative(std::string m) const {
  // DICOM UIDs (dotted digit groups) identify a patient's study: not for clients' eyes. The
  // operator's `fluoro info FOLDER` lists a folder's series.
  static const std::regex uid(R"(\b[0-9]+(\.[0-9]+){5,}\b)");
  m = std::regex_replace(m, uid, "<UID>");
  if (m.find("choose one with --series") != std::string::npos)
    m = m.substr(0, m.find("choose one with --series")) +
        "choose one with \"series\" (fluoro info FOLDER lists them)";
  for (const fs::path& p : {root_, upload_dir_}) {
    if (p.empty()) continue;
    const std::string abs = p.string() + "/";
    for (std::size_t at; (at = m.find(abs)) != std::string::npos;)
      m.replace(at, abs.size(), p == root_ ? "" : "upload:");
    for (std::size_t at; (at = m.find(p.string())) != std::string::npos;)
      m.replace(at, p.string().size(), p == root_ ? "." : "upload:");
  }
  return protocol::printable(m, 400);
}

// ---- Checks before a read ----
void VolumeRegistry::check_before_read(const fs::path& file, bool in_root,
                                       const std::string& field) const {
  const std::string shown = in_root ? fs::relative(file, root_).string() : "the upload";
  if (fs::is_directory(file)) {
    // A DICOM folder: GDCM opens every file in it, so each must be a plain file inside the root.
    std::error_code ec;
    std::size_t n = 0;
    for (const auto& d : fs::directory_iterator(file, ec)) {
      if (++n > 100000)
        throw ApiError(ErrorCode::unprocessable, field,
                       "'" + shown + "' holds over 100000 entries");
      const fs::path c = fs::weakly_canonical(d.path(), ec);
      if (ec || !inside(root_, c))
        throw ApiError(ErrorCode::forbidden, field,
                       "'" + shown + "' holds a link that leads outside the data root");
      const auto st = fs::status(c, ec);
      if (!fs::is_regular_file(st) && !fs::is_directory(st))
        throw ApiError(ErrorCode::forbidden, field,
                       "'" + shown + "' holds an entry that is not a regular file");
    }
    return;  // GDCM reads slices one at a time: the GPU budget is checked once they are read
  }
  VolumeHeader h;
  try {
    h = read_header(file.string());
  } catch (const std::exception& e) {
    throw ApiError(ErrorCode::unprocessable, field, relative(e.what()));
  }
  for (const std::string& d : h.data_files) {
    if (!in_root)
      throw ApiError(ErrorCode::unprocessable, field,
                     "an upload must carry its voxels inline (its header names a data file, '" +
                         protocol::printable(fs::path(d).filename().string()) + "')");
    std::error_code ec;
    const fs::path c = fs::weakly_canonical(d, ec);
    if (ec || !inside(root_, c))
      throw ApiError(ErrorCode::forbidden, field,
                     "'" + shown + "' names a data file outside the data root");
    if (!fs::is_regular_file(fs::status(c, ec)))
      throw ApiError(ErrorCode::forbidden, field,
                     "'" + shown + "' names a data file that is missing or not a regular file");
  }
  if (!h.data_files.empty()) {  // the data file is safe to open: now its header proper
    try {
      VolumeHeader full = read_header(file.string(), true);
      h.dims = full.dims;
      h.voxel_bytes = full.voxel_bytes;
    } catch (const std::exception& e) {
      throw ApiError(ErrorCode::unprocessable, field, relative(e.what()));
    }
  }
  const std::size_t voxels = std::size_t(h.dims.x) * h.dims.y * h.dims.z;
  const auto dims =
      std::to_string(h.dims.x) + "x" + std::to_string(h.dims.y) + "x" + std::to_string(h.dims.z);
  if (voxels > max_voxels_)
    throw ApiError(ErrorCode::unprocessable, field,
                   "'" + shown + "' declares " + dims + " voxels, more than the " +
                       std::to_string(max_voxels_) + " allowed (--max-voxels)");
  if (std::max({h.dims.x, h.dims.y, h.dims.z}) > max_axis_)
    throw ApiError(ErrorCode::gpu_budget, field,
                   "'" + shown + "' is " + dims + ": over the GPU's 3D texture limit of " +
                       std::to_string(max_axis_) + " per axis");
  const glm::ivec3 b = (h.dims + 7) / 8;
  const std::size_t need = voxels * 2 + std::size_t(b.x) * b.y * b.z;
  if (need > budget_)
    throw ApiError(ErrorCode::gpu_budget, field,
                   "'" + shown + "' needs " + mib(need) +
                       " of GPU memory, more than the whole budget of " + mib(budget_));
  // Completeness (a cut NIfTI, a gzip that does not end) is load_volume's own first check.
}

// ---- Uploads ----
void VolumeRegistry::load_upload(const std::shared_ptr<UploadFile>& upload,
                                 const std::string& filename, const std::string& name, Done done) {
  std::string lower = filename;
  std::transform(lower.begin(), lower.end(), lower.begin(),
                 [](unsigned char c) { return char(std::tolower(c)); });
  std::string ext;
  for (const char* x : {".nii.gz", ".nii", ".nrrd", ".mha"})
    if (ends_with(lower, x)) {
      ext = x;
      break;
    }
  if (ext.empty())
    throw ApiError(ErrorCode::bad_request, "filename",
                   "'" + protocol::printable(filename) +
                       "': an upload must be one file: .nii, .nii.gz, .nrrd or .mha (DICOM folders "
                       "load by path)");
  auto e = std::make_shared<VolumeEntry>();
  {
    std::lock_guard lock(mutex_);
    e->id = "v" + std::to_string(next_id_++);
    e->source = "upload";
    e->name = protocol::printable(name.empty() ? filename : name);
    entries_[e->id] = e;
  }
  // The format comes from the name: the file takes the entry's id and the extension.
  const fs::path file = upload_dir_ / (e->id + ext);
  std::error_code ec;
  fs::rename(upload->path, file, ec);
  if (ec) {
    drop(e->id);
    throw ApiError(ErrorCode::internal, "", "cannot store the upload: " + ec.message());
  }
  upload->path = file;  // removed with the last reference, once read
  try {
    read_and_upload(
        e,
        [this, upload, file] {
          check_before_read(file, false, "body");
          return load_volume(file.string());
        },
        std::move(done));
  } catch (...) {
    drop(e->id);
    throw;
  }
}

}  // namespace fluoro::server
