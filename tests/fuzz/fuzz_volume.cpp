// libFuzzer: a volume file as an upload reaches the reader: the first byte picks the format
// (.nii, .nii.gz, .nrrd, .mha), the rest is the file. The header checks run first, as fluorod
// runs them (inline data only, at most 2^22 voxels here), then the read. Every refusal is a
// std::exception; nothing may crash, hang or allocate past the header's promise.
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <fstream>
#include <string>

#include "fluoro/renderer/volume_io.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  static const char* exts[] = {".nii", ".nii.gz", ".nrrd", ".mha"};
  static const std::string base = "/tmp/fluoro-fuzz-volume-" + std::to_string(::getpid());
  const std::string path = base + exts[data[0] % 4];
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data + 1), std::streamsize(size - 1));
  }
  try {
    const auto h = fluoro::read_header(path);
    if (h.data_files.empty() &&
        std::size_t(h.dims.x) * h.dims.y * h.dims.z <= (std::size_t(1) << 22)) {
      fluoro::check_complete(path, h);
      (void)fluoro::load_volume(path);
    }
  } catch (const std::exception&) {
  }
  std::remove(path.c_str());
  return 0;
}
