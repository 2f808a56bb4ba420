// What the registry's two files share (volumes.cpp: the entries, the loader and the GPU upload;
// volume_files.cpp: paths, label files, uploads and the checks before a read). Private.
#pragma once

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <string>

namespace fluoro::server::detail {

inline  // Whether `p` (canonical) lies inside `root` (canonical).
    bool
    inside(const std::filesystem::path& root, const std::filesystem::path& p) {
  auto [r, f] = std::mismatch(root.begin(), root.end(), p.begin(), p.end());
  return r == root.end();
}

inline std::string mib(std::size_t b) {
  char s[32];
  std::snprintf(s, sizeof s, "%.1f MiB", double(b) / double(1 << 20));
  return s;
}

inline bool ends_with(const std::string& s, const std::string& end) {
  return s.size() >= end.size() && s.compare(s.size() - end.size(), end.size(), end) == 0;
}

}  // namespace fluoro::server::detail
