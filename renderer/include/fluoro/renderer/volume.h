// A CT volume as the renderer holds it: HU samples (int16) on a grid mapped to patient LPS mm.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <glm/glm.hpp>

namespace fluoro {

// Voxel grid in the patient frame (DICOM LPS, millimetres). Voxel centres sit at integer indices;
// the volume box spans index -0.5 ... n-0.5 on each axis.
//   lps = origin + direction * diag(spacing) * index
struct VolumeGrid {
  glm::ivec3 dims{0};         // voxels along i, j, k
  glm::dvec3 spacing{1.0};    // mm between voxel centres along i, j, k
  glm::dvec3 origin{0.0};     // LPS mm of the centre of voxel (0,0,0)
  glm::dmat3 direction{1.0};  // columns: LPS unit vectors of the i, j, k axes

  std::size_t voxel_count() const { return std::size_t(dims.x) * dims.y * dims.z; }
  glm::dmat3 index_to_lps_linear() const;  // direction * diag(spacing)
  glm::dvec3 index_to_lps(glm::dvec3 index) const;
  glm::dvec3 lps_to_index(glm::dvec3 lps) const;
  glm::dvec3 box_centre_lps() const;  // centre of the volume box (default isocentre)
  // Throws std::invalid_argument naming the field when dims, spacing or direction are unusable.
  void validate() const;
};

// The patient's tags of a DICOM series (its files' Patient module), exactly as the file holds
// them: unchecked bytes (dicom::patient_identity checks them before any is written out).
// Empty for the other formats, which carry no identity.
struct PatientTags {
  std::string name, id, birth_date, sex;  // (0010,0010), (0010,0020), (0010,0030), (0010,0040)
  bool empty() const { return name.empty() && id.empty() && birth_date.empty() && sex.empty(); }
};

struct Volume {
  std::string name;  // where it came from (file, folder or "phantom")
  VolumeGrid grid;
  PatientTags patient;
  std::vector<std::int16_t> hu;  // x fastest, then y, then z; Hounsfield units

  std::int16_t at(int i, int j, int k) const {
    return hu[(std::size_t(k) * grid.dims.y + j) * grid.dims.x + i];
  }
  std::array<std::int16_t, 2> hu_range() const;  // {min, max}
  // Bytes a GPU-resident copy takes (one 16-bit texel per voxel).
  std::size_t gpu_bytes() const { return grid.voxel_count() * sizeof(std::int16_t); }
};

// HU values below this are padding or air; the renderer and references clamp to it
// (CT padding of -2048 or -3024 must come out as air, see docs/PHYSICS.md).
inline constexpr std::int16_t kHuAirClamp = -1024;

}  // namespace fluoro
