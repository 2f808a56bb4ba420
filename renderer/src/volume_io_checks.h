// Private: the checks (volume_io_checks.cpp, no ITK) that volume_io.cpp puts a file through
// before ITK sees it.
#pragma once

#include <string>
#include <utility>
#include <vector>

namespace fluoro::detail {

bool ends_with(const std::string& s, const std::string& suffix);  // ignoring case
// MetaImage and NRRD headers: their fields, MetaImage's lines, the one data file named.
std::vector<std::pair<std::string, std::string>> header_fields(const std::string& path, char sep);
void check_meta_lines(const std::string& path);
std::string one_data_file(const std::string& header, const std::string& named);
// A NIfTI header's spacing and orientation: what a scan can have.
void check_nifti_geometry(const std::string& path);

}  // namespace fluoro::detail
