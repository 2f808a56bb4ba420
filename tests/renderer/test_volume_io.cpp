// Reading and writing volumes: round trips keep LPS geometry, bad files fail naming the file
// and the reason, and the real CT scans in the data folder load and render with every method.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <vector>

#include <png.h>

#include "fluoro/renderer/image_io.h"
#include "fluoro/renderer/phantom.h"
#include "fluoro/renderer/reference.h"
#include "fluoro/renderer/volume_io.h"
#include "support/renderer.h"

namespace fluoro {
namespace {

namespace fs = std::filesystem;

fs::path temp_dir(const std::string& name) {
  const fs::path d =
      fs::temp_directory_path() / ("fluoro_test_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// The message of the std::runtime_error thrown by f, or "" if none was thrown.
template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "";
}

TEST(VolumeIo, RoundTripsKeepGeometryAndValues) {
  auto v = test::random_volume({17, 12, 9}, {0.7, 0.9, 2.5}, -3024, 3071, 9);
  v->grid.origin = {-120.5, 33.25, 410.0};
  // An oblique, left-handed-looking acquisition: axes permuted and flipped.
  v->grid.direction = glm::dmat3(glm::dvec3(0, 1, 0), glm::dvec3(-1, 0, 0), glm::dvec3(0, 0, -1));
  const fs::path d = temp_dir("roundtrip");
  for (const char* ext : {".mha", ".mhd", ".nii", ".nii.gz", ".nrrd", ".nhdr"}) {
    const std::string path = (d / (std::string("v") + ext)).string();
    write_volume(*v, path);
    const Volume r = load_volume(path);
    EXPECT_EQ(r.grid.dims, v->grid.dims) << ext;
    for (int a = 0; a < 3; ++a) {
      EXPECT_NEAR(r.grid.spacing[a], v->grid.spacing[a], 1e-5) << ext;
      EXPECT_NEAR(r.grid.origin[a], v->grid.origin[a], 1e-4) << ext;
      for (int b = 0; b < 3; ++b)
        EXPECT_NEAR(r.grid.direction[a][b], v->grid.direction[a][b], 1e-6) << ext;
    }
    EXPECT_EQ(r.hu, v->hu) << ext;
  }
  fs::remove_all(d);
}

TEST(VolumeIo, BadInputsNameTheFileAndTheReason) {
  const fs::path d = temp_dir("bad");
  EXPECT_NE(error_of([&] {
              load_volume((d / "missing.nii").string());
            }).find("missing.nii: no such file"),
            std::string::npos);
  std::ofstream(d / "notes.txt") << "hello";
  EXPECT_NE(
      error_of([&] { load_volume((d / "notes.txt").string()); }).find("unsupported file type"),
      std::string::npos);
  std::ofstream(d / "garbage.mha") << "this is not a MetaImage header\n\x01\x02";
  std::string e = error_of([&] { load_volume((d / "garbage.mha").string()); });
  EXPECT_NE(e.find("garbage.mha"), std::string::npos) << e;
  // A header promising more voxels than the file holds.
  std::ofstream(d / "short.mha") << "ObjectType = Image\nNDims = 3\nDimSize = 64 64 64\n"
                                    "ElementType = MET_SHORT\nElementDataFile = LOCAL\n"
                                 << std::string(100, '\0');
  e = error_of([&] { load_volume((d / "short.mha").string()); });
  EXPECT_NE(e.find("short.mha: pixel data is truncated"), std::string::npos) << e;
  fs::create_directories(d / "empty");
  e = error_of([&] { load_volume((d / "empty").string()); });
  EXPECT_NE(e.find("no DICOM series"), std::string::npos) << e;
  fs::remove_all(d);
}

TEST(VolumeIo, HeadersAreReadWithoutTheirVoxelsAndCutFilesAreRefused) {
  const fs::path d = temp_dir("headers");
  const Volume v = Phantom::thorax().voxelize(Phantom::grid({20, 18, 16}, glm::dvec3(0.0)));
  for (const char* ext : {".nii", ".nii.gz", ".nrrd", ".mha"}) {
    const std::string f = (d / (std::string("v") + ext)).string();
    write_volume(v, f);
    const VolumeHeader h = read_header(f);
    EXPECT_EQ(h.dims, glm::ivec3(20, 18, 16)) << ext;
    EXPECT_EQ(h.voxel_bytes, 20u * 18 * 16 * 2) << ext;
    EXPECT_TRUE(h.data_files.empty()) << ext;
    EXPECT_NO_THROW(check_complete(f, h)) << ext;
  }
  // Cut at 40 %: a plain NIfTI short of its voxels, a gzip stream that does not end.
  for (const char* ext : {".nii", ".nii.gz"}) {
    const fs::path f = d / (std::string("v") + ext);
    fs::resize_file(f, fs::file_size(f) * 4 / 10);
    const std::string e = error_of([&] { load_volume(f.string()); });
    EXPECT_NE(e.find("truncated"), std::string::npos) << ext << ": " << e;
  }
  // A header that names its data elsewhere is reported, not opened.
  std::ofstream(d / "elsewhere.mhd")
      << "ObjectType = Image\nNDims = 3\nDimSize = 4 4 4\n"
         "ElementType = MET_SHORT\nElementDataFile = ../x/voxels.raw\n";
  const VolumeHeader h = read_header((d / "elsewhere.mhd").string());
  ASSERT_EQ(h.data_files.size(), 1u);
  EXPECT_EQ(fs::path(h.data_files[0]), (d / "../x/voxels.raw").lexically_normal());
  std::ofstream(d / "list.mhd")
      << "ObjectType = Image\nNDims = 3\nDimSize = 4 4 4\nElementType = MET_SHORT\n"
         "ElementDataFile = LIST\na.raw\nb.raw\n";
  EXPECT_NE(error_of([&] { read_header((d / "list.mhd").string()); }).find("list or pattern"),
            std::string::npos);
  std::ofstream(d / "far.nhdr") << "NRRD0004\ntype: short\ndimension: 3\nsizes: 4 4 4\nencoding: "
                                   "raw\ndata file: /dev/zero\n\n";
  EXPECT_EQ(read_header((d / "far.nhdr").string()).data_files,
            std::vector<std::string>{"/dev/zero"});
  // Headers whose sizes would send a reader into a loop are refused before it runs: MetaIO
  // spun for good on a negative NDims (found by the fuzzer, tests/fuzz/corpus/fuzz_volume).
  const std::string mha_head = "ObjectType = Image\nElementType = MET_SHORT\n";
  for (const auto& [name, fields] : std::vector<std::pair<std::string, std::string>>{
           {"negative_ndims.mha", "NDims = -1\nDimSize = 4 4 4\n"},
           {"huge_ndims.mha", "NDims = 1000000000\nDimSize = 4 4 4\n"},
           {"short_dimsize.mha", "NDims = 3\nDimSize = 4 4\n"},
           {"zero_dimsize.mha", "NDims = 3\nDimSize = 4 0 4\n"},
           {"channels.mha", "NDims = 3\nDimSize = 4 4 4\nElementNumberOfChannels = 100000\n"}}) {
    std::ofstream(d / name) << mha_head << fields << "ElementDataFile = LOCAL\n"
                            << std::string(128, '\0');
    const std::string e = error_of([&] { load_volume((d / name).string()); });
    EXPECT_NE(e.find(name), std::string::npos) << name << ": " << e;
  }
  // A key longer than MetaIO's 255-byte field overflowed it (the fuzzer's third find).
  std::ofstream(d / "long_key.mha")
      << "ObjectType = Image\nNDims = 3\n"
      << std::string(400, 'K') << " = 1\n"
      << "DimSize = 4 4 4\nElementType = MET_SHORT\nElementDataFile = LOCAL\n"
      << std::string(128, '\0');
  EXPECT_NE(
      error_of([&] { load_volume((d / "long_key.mha").string()); }).find("a key must be 1 to 64"),
      std::string::npos);
  // MetaIO reads past a blank line: a data-file pattern after one divided by zero in MetaIO
  // (the fuzzer's fourth find); the header check reads on as far as MetaIO does.
  std::ofstream(d / "blank_then_pattern.mha")
      << "ObjectType = Image\nNDims = 3\n\nDimSize = 4 4 4\n"
      << "ElementType = MET_SHORT\nElementDataFile = a%03d.raw\n";
  EXPECT_NE(error_of([&] {
              load_volume((d / "blank_then_pattern.mha").string());
            }).find("list or pattern"),
            std::string::npos);
  // Voxels as text in a 4-D MetaImage corrupted MetaIO's heap (the fuzzer's fifth find): text
  // voxels are refused by name, binary ones still load.
  for (const char* value : {"False", "no", "0", ""}) {
    std::ofstream(d / "text.mha") << "ObjectType = Image\nNDims = 4\nBinaryData = " << value
                                  << "\nDimSize = 2 2 2 2\nElementType = MET_SHORT\n"
                                     "ElementDataFile = LOCAL\n1 2 3 4 5 6 7 8 9 10 11 12\n";
    EXPECT_NE(error_of([&] {
                load_volume((d / "text.mha").string());
              }).find("header line 3: voxels written as text"),
              std::string::npos)
        << value;
  }
  std::ofstream(d / "binary.mha") << "ObjectType = Image\nNDims = 3\nBinaryData = True\n"
                                     "DimSize = 2 2 2\nElementType = MET_SHORT\n"
                                     "ElementDataFile = LOCAL\n"
                                  << std::string(16, '\x01');
  EXPECT_EQ(load_volume((d / "binary.mha").string()).grid.dims, glm::ivec3(2, 2, 2));
  // Without the key MetaIO reads binary too (measured with ITK 5.2), and so the check lets it by.
  std::ofstream(d / "no_key.mha") << "ObjectType = Image\nNDims = 3\nDimSize = 2 2 2\n"
                                     "ElementType = MET_SHORT\nElementDataFile = LOCAL\n"
                                  << std::string(16, '\x01');
  for (const char* name : {"binary.mha", "no_key.mha"})
    EXPECT_EQ(load_volume((d / name).string()).hu[7], 257) << name;  // 0x0101
  std::ofstream(d / "dims.nrrd")
      << "NRRD0004\ntype: short\ndimension: -3\nsizes: 4 4 4\nencoding: raw\n\n";
  EXPECT_NE(error_of([&] { load_volume((d / "dims.nrrd").string()); }).find("dimension must be"),
            std::string::npos);
  // A NIfTI whose spacing is not finite made ITK abort the process (the fuzzer's second find).
  {
    const fs::path f = d / "nan_spacing.nii";
    write_volume(v, f.string());
    std::fstream io(f, std::ios::in | std::ios::out | std::ios::binary);
    const float nan = std::numeric_limits<float>::quiet_NaN();
    io.seekp(80);  // pixdim[1]
    io.write(reinterpret_cast<const char*>(&nan), 4);
    io.close();
    EXPECT_NE(error_of([&] {
                load_volume(f.string());
              }).find("pixdim (voxel spacing or orientation) is nan"),
              std::string::npos);
  }
  // A gzip that inflates past what its header declares stops there (a decompression bomb).
  const std::string gz = (d / "bomb.nii.gz").string();
  write_volume(v, gz);
  VolumeHeader small = read_header(gz);
  small.voxel_bytes /= 8;  // as if the header promised an eighth
  EXPECT_NE(error_of([&] { check_complete(gz, small, 0); }).find("more than its header declares"),
            std::string::npos);
  fs::remove_all(d);
}

// Real data: ../shared/data/ct (or $FLUORO_DATA_DIR/ct).
struct RealCt {
  const char* folder;
  const char* file;  // "" for a DICOM folder
  glm::ivec3 dims;
  glm::dvec3 spacing;
  PatientTags patient;  // as the files hold them (dcmdump); a MetaImage holds none
};
const RealCt kScans[] = {
    {"head_ct_invesalius_0051", "0051.mhd", {256, 256, 108}, {0.957, 0.957, 1.5}, {}},
    {"chest_ct_lidc_idri_0001",
     "",
     {512, 512, 133},
     {0.703, 0.703, 2.5},
     {"", "LIDC-IDRI-0001", "", ""}},
    {"abdomen_ct_pancreatic_ct_cbct_seg_001",
     "",
     {512, 512, 134},
     {1.074, 1.074, 3.0},
     {"Pancreas-CT-CB_001", "Pancreas-CT-CB_001", "", "M"}},
};

std::string scan_path(const RealCt& s) {
  const fs::path dir = fs::path(test::data_dir()) / "ct" / s.folder;
  if (!fs::exists(dir)) return "";
  if (!*s.file) return dir.string();
  for (const auto& e : fs::directory_iterator(dir))
    if (e.path().extension() == ".mhd") return e.path().string();
  return "";
}

// PNG frames (fluorod's png16, POST /v1/render) decode, with a second reader (libpng's own
// simplified API), to exactly the values raw16 frames carry; 8-bit to the same rounding.
TEST(ImageIo, PngFramesDecodeToTheDisplayValues) {
  Image display(37, 23);  // odd sizes: rows are not padded
  for (std::size_t k = 0; k < display.px.size(); ++k)
    display.px[k] = double((k * 7919) % 1000) / 999.0;
  display.px[0] = 0.0;
  display.px[1] = 1.0;
  const std::vector<std::uint16_t> raw16 = display_u16(display);
  for (int bits : {16, 8}) {
    const std::vector<unsigned char> file = encode_png(display, bits);
    png_image img{};
    img.version = PNG_IMAGE_VERSION;
    ASSERT_TRUE(png_image_begin_read_from_memory(&img, file.data(), file.size())) << img.message;
    EXPECT_EQ(img.width, 37u);
    EXPECT_EQ(img.height, 23u);
    EXPECT_EQ(PNG_IMAGE_SAMPLE_CHANNELS(img.format), 1u) << "grey";
    EXPECT_EQ(PNG_IMAGE_SAMPLE_COMPONENT_SIZE(img.format), unsigned(bits / 8));
    // Read back linear: libpng's simplified API would apply the sRGB curve to 8-bit into 16.
    img.format = bits == 16 ? PNG_FORMAT_LINEAR_Y : PNG_FORMAT_GRAY;
    std::vector<unsigned char> px(PNG_IMAGE_SIZE(img));
    ASSERT_TRUE(png_image_finish_read(&img, nullptr, px.data(), 0, nullptr)) << img.message;
    int wrong = 0;
    for (std::size_t k = 0; k < raw16.size(); ++k) {
      const unsigned got =
          bits == 16 ? reinterpret_cast<const std::uint16_t*>(px.data())[k] : px[k];
      const unsigned want = bits == 16 ? raw16[k] : unsigned(std::lround(display.px[k] * 255.0));
      wrong += got != want;
    }
    EXPECT_EQ(wrong, 0) << bits << "-bit";
  }
  EXPECT_THROW(encode_png(display, 12), std::invalid_argument);
  EXPECT_THROW(encode_png(Image(0, 0), 16), std::invalid_argument);
}

TEST(RealCt, EachScanLoadsAndRendersWithEveryMethod) {
  for (const RealCt& s : kScans) {
    const std::string path = scan_path(s);
    if (path.empty())
      GTEST_SKIP() << "real CT data absent: " << test::data_dir() << "/ct/" << s.folder
                   << " not found (set FLUORO_DATA_DIR); skipped";
    auto v = std::make_shared<Volume>(load_volume(path));
    EXPECT_EQ(v->grid.dims, s.dims) << path;
    EXPECT_EQ(v->patient.name, s.patient.name) << path;
    EXPECT_EQ(v->patient.id, s.patient.id) << path;
    EXPECT_EQ(v->patient.birth_date, s.patient.birth_date) << path;
    EXPECT_EQ(v->patient.sex, s.patient.sex) << path;
    for (int a = 0; a < 3; ++a) EXPECT_NEAR(v->grid.spacing[a], s.spacing[a], 2e-3) << path;
    const auto range = v->hu_range();
    EXPECT_LE(range[0], -1000) << path;  // air (or padding) is present
    EXPECT_GE(range[1], 1500) << path;   // and bone
    const int id = test::renderer().add_volume(v);
    const Attenuation att = Attenuation::water_linear(0.0206);
    for (auto [a, b] : {std::pair{0.0, 0.0}, std::pair{-35.0, 25.0}}) {
      const Projection p = test::projection(a, b, 48, v->grid.box_centre_lps(), 1100, 750, 300);
      const Image ref = render_trilinear_reference(*v, p, att);
      for (Method m : {Method::raymarch, Method::slices, Method::seed, Method::siddon}) {
        RenderSettings rs;
        rs.method = m;
        rs.attenuation = att;
        const ErrorStats e = compare(test::renderer().render(id, p, rs).line_integral, ref);
        std::printf("  %-40s %-8s pose %4.0f,%4.0f  mean %.2e  p99 %.2e\n", s.folder, to_string(m),
                    a, b, e.mean_rel, e.p99_rel);
        EXPECT_TRUE(e.finite);
        EXPECT_GT(e.rays, 48 * 48 / 4) << "the scan should fill the detector";
        const double bound = m == Method::seed ? 0.7 : m == Method::siddon ? 2e-2 : 2e-3;
        EXPECT_LT(e.mean_rel, bound) << s.folder << " " << to_string(m);
      }
    }
    test::renderer().remove_volume(id);
  }
}

// The patient is the series' own only where every file names the same one (dcmodify, DCMTK,
// gives one file another PatientID); a single .dcm file names its own.
TEST(RealCt, ThePatientIsTheSeriesOwnOnlyWhenEveryFileAgrees) {
  const fs::path chest = fs::path(test::data_dir()) / "ct" / "chest_ct_lidc_idri_0001";
  if (!fs::exists(chest))
    GTEST_SKIP() << "real CT data absent: " << chest << " not found (set FLUORO_DATA_DIR)";
  if (std::system("command -v dcmodify > /dev/null") != 0)
    FAIL() << "dcmodify is not installed (Debian dcmtk; scripts/install-deps.sh --test)";
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(chest))
    if (e.path().extension() == ".dcm") files.push_back(e.path());
  std::sort(files.begin(), files.end());
  ASSERT_GE(files.size(), 4u);
  const fs::path d = temp_dir("patients");
  for (std::size_t k = 0; k < 4; ++k) {
    fs::copy_file(files[k], d / files[k].filename());
    fs::permissions(d / files[k].filename(), fs::perms::owner_write, fs::perm_options::add);
  }
  EXPECT_EQ(load_volume(d.string()).patient.id, "LIDC-IDRI-0001");
  EXPECT_EQ(load_volume((d / files[0].filename()).string()).patient.id, "LIDC-IDRI-0001");
  const std::string edit =
      "dcmodify -nb -m \"(0010,0020)=SOMEONE-ELSE\" " + (d / files[2].filename()).string();
  ASSERT_EQ(std::system((edit + " > /dev/null").c_str()), 0) << edit;
  const Volume mixed = load_volume(d.string());
  EXPECT_EQ(mixed.grid.dims.z, 4);
  EXPECT_TRUE(mixed.patient.empty()) << mixed.patient.id;
  EXPECT_EQ(load_volume((d / files[2].filename()).string()).patient.id, "SOMEONE-ELSE");
  fs::remove_all(d);
}

TEST(RealCt, DicomFolderProblems) {
  const fs::path chest = fs::path(test::data_dir()) / "ct" / "chest_ct_lidc_idri_0001";
  const fs::path abdomen =
      fs::path(test::data_dir()) / "ct" / "abdomen_ct_pancreatic_ct_cbct_seg_001";
  if (!fs::exists(chest) || !fs::exists(abdomen))
    GTEST_SKIP() << "real CT data absent under " << test::data_dir() << "/ct; skipped";
  const fs::path d = temp_dir("dicom");
  // Two series in one folder: the error lists both, and --series picks one.
  int n = 0;
  for (const fs::path& src : {chest, abdomen})
    for (const auto& e : fs::directory_iterator(src))
      if (e.path().extension() == ".dcm")
        fs::create_symlink(e.path(), d / (std::to_string(n++) + ".dcm"));
  const auto series = list_dicom_series(d.string());
  ASSERT_EQ(series.size(), 2u);
  const std::string e = error_of([&] { load_volume(d.string()); });
  EXPECT_NE(e.find("2 DICOM series"), std::string::npos) << e;
  EXPECT_NE(e.find(series[0].uid), std::string::npos) << e;
  EXPECT_NE(e.find(series[1].uid), std::string::npos) << e;
  for (const auto& s : series) EXPECT_EQ(load_volume(d.string(), s.uid).grid.dims.z, int(s.files));
  EXPECT_NE(error_of([&] {
              load_volume(d.string(), "1.2.3.4");
            }).find("no DICOM series with UID 1.2.3.4"),
            std::string::npos);
  // A corrupt slice: the real file cut short.
  const fs::path bad = temp_dir("corrupt");
  fs::path first;
  for (const auto& e : fs::directory_iterator(chest))
    if (e.path().extension() == ".dcm" && (first.empty() || e.path() < first)) first = e.path();
  {
    std::ifstream in(first, std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(in)), {});
    std::ofstream(bad / "cut.dcm", std::ios::binary) << bytes.substr(0, bytes.size() / 3);
  }
  const std::string ce = error_of([&] { load_volume((bad / "cut.dcm").string()); });
  EXPECT_NE(ce.find("cut.dcm: pixel data is truncated"), std::string::npos) << "[" << ce << "]";
  // And inside a series folder: the series read fails, naming the folder.
  for (const auto& e : fs::directory_iterator(chest))
    if (e.path().extension() == ".dcm" && e.path() != first)
      fs::create_symlink(e.path(), bad / e.path().filename());
  const std::string se = error_of([&] { load_volume(bad.string()); });
  EXPECT_NE(se.find("truncated or corrupt"), std::string::npos) << se;
  fs::remove_all(d);
  fs::remove_all(bad);
}

}  // namespace
}  // namespace fluoro
