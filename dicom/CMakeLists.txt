# fluoro_dicom: recorded runs as DICOM XA multi-frame files. DCMTK (Debian libdcmtk-dev) stays
# inside run.cpp; the public header has plain types only.
find_package(DCMTK REQUIRED)
add_library(fluoro_dicom src/run.cpp)
target_include_directories(fluoro_dicom PUBLIC include)
target_link_libraries(fluoro_dicom PRIVATE DCMTK::dcmdata)
