// Files the server keeps under --state-dir (recorded runs, the PACS queue).
#pragma once

#include <string>

namespace fluoro::server {

// `bytes` as the file `path`, whole or not at all: written to path + ".tmp", synced, then
// renamed over it, so a crash leaves no half file (a scan at the start removes the .tmp). Never
// through a link. Throws std::runtime_error naming the file (a full disk, no permission).
void write_whole(const std::string& path, const std::string& bytes);

}  // namespace fluoro::server
