// A DCMTK file as Part 10 bytes (explicit VR little endian), for the runs and the dose reports.
#pragma once

#include <cstddef>
#include <string>

class DcmFileFormat;

namespace fluoro::dicom {

// Throws std::runtime_error with DCMTK's reason. `reserve`: the bytes expected.
std::string part10_bytes(DcmFileFormat& file, std::size_t reserve = 0);

}  // namespace fluoro::dicom
