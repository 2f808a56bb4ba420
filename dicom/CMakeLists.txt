# fluoro_dicom: recorded runs as DICOM XA multi-frame files, and dose reports as X-Ray Radiation
# Dose SRs (dcmsr). DCMTK (Debian libdcmtk-dev) stays inside src/; the public headers have plain
# types only.
find_package(DCMTK REQUIRED)
add_library(fluoro_dicom src/run.cpp src/rdsr.cpp)
target_include_directories(fluoro_dicom PUBLIC include)
target_link_libraries(fluoro_dicom PRIVATE DCMTK::dcmdata DCMTK::dcmsr)
