// What the DICOM tests share: a command's output (dciodvfy, dsrdump) and a scratch file's path.
#pragma once

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <stdexcept>
#include <string>

namespace fluoro::test {

// The command's stdout and stderr together.
inline std::string run_command(const std::string& cmd) {
  std::string out;
  FILE* p = popen((cmd + " 2>&1").c_str(), "r");
  if (!p) throw std::runtime_error("cannot run " + cmd);
  char buf[4096];
  while (std::size_t n = std::fread(buf, 1, sizeof buf, p)) out.append(buf, n);
  pclose(p);
  return out;
}

// A path in the temporary folder, this process's own.
inline std::filesystem::path temp_file(const std::string& name) {
  return std::filesystem::temp_directory_path() /
         ("fluoro-test-" + std::to_string(getpid()) + "-" + name);
}

}  // namespace fluoro::test
