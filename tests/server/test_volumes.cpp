// Volumes end to end: real DICOM uploaded once, the GPU budget, label volumes, loads beside
// streaming sessions, the vessels' axes.
#include <sys/stat.h>

#include <fstream>
#include "../../client-demo/trainer/vessel_path.h"  // header-only: fluoro-trainer's path

#include "support/daemon.h"

namespace fluoro::test {
namespace {

TEST(Server, TwoSessionsOnOneRealDicomVolumeUploadItOnce) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  Daemon d({"--data-root", data.root.string()});
  const double bytes0 = get_json(d.url(), "/healthz")["gpu_bytes"];
  auto r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"chest"})");
  ASSERT_EQ(r.status, 201) << r.body;
  const json v = json::parse(r.body);
  EXPECT_EQ(v["dims"][0], 512);
  EXPECT_EQ(v["dims"][1], 512);
  EXPECT_EQ(v["state"], "ready");
  const double bytes1 = get_json(d.url(), "/healthz")["gpu_bytes"];
  EXPECT_NEAR(bytes1 - bytes0, v["gpu_bytes"].get<double>(), 1.0);
  EXPECT_GT(v["gpu_bytes"].get<double>(), 512.0 * 512 * 2 * 100);

  Collector c1, c2;
  c1.keep_payloads = c2.keep_payloads = false;
  SessionSpec spec = small_spec(64, 10);
  spec.volume = v["id"].get<std::string>();
  SessionClient s1(d.url(), spec, c1.handlers());
  SessionClient s2(d.url(), spec, c2.handlers());
  ASSERT_TRUE(c1.wait([&] { return c1.frames.size() >= 2; }));
  ASSERT_TRUE(c2.wait([&] { return c2.frames.size() >= 2; }));
  EXPECT_EQ(get_json(d.url(), "/healthz")["gpu_bytes"].get<double>(), bytes1)
      << "the second session re-uploaded";
  EXPECT_EQ(get_json(d.url(), "/v1/volumes/" + spec.volume.value())["sessions"], 2);
  // The same path again: the volume already held, not a second copy.
  r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"chest/"})");
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(json::parse(r.body)["id"], v["id"]);
  // In use: refused; unused: deleted and its GPU bytes freed.
  EXPECT_EQ(refusal(http_request(d.url(), "DELETE", "/v1/volumes/" + spec.volume.value())).first,
            409);
  s1.remove();
  s2.remove();
  EXPECT_EQ(http_request(d.url(), "DELETE", "/v1/volumes/" + spec.volume.value()).status, 204);
  EXPECT_EQ(get_json(d.url(), "/healthz")["gpu_bytes"].get<double>(), bytes0);
}

TEST(Server, OverTheGpuBudgetUnusedVolumesAreEvictedAndALoadThatCannotFitIsRefused) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  // Phantom 3.7 MiB + head 13.5 MiB fit 20 MiB; one more phantom-sized volume does not.
  Daemon d({"--data-root", data.root.string(), "--gpu-budget-mb", "20", "--max-upload-mb", "16"});
  auto r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"head/head_ct_0051.mhd"})");
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string head = json::parse(r.body)["id"];
  const fs::path nii = scratch("upload") / "phantom.nii";
  Volume ph = Phantom::thorax().voxelize(Phantom::grid({128, 128, 118}, glm::dvec3(0.0)));
  write_volume(ph, nii.string());
  std::ifstream in(nii, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  r = http_request(d.url(), "POST", "/v1/volumes/upload?filename=phantom.nii&name=uploaded", bytes,
                   "application/octet-stream");
  ASSERT_EQ(r.status, 201) << r.body;
  const json up = json::parse(r.body);
  EXPECT_EQ(up["dims"][2], 118);
  EXPECT_EQ(http_request(d.url(), "GET", "/v1/volumes/" + head).status, 404)
      << "the unused head was not evicted";
  EXPECT_EQ(metric(d.url(), "fluoro_volumes_evicted_total"), 1);
  const auto gone = http_request(d.url(), "POST", "/v1/sessions", R"({"volume":")" + head + "\"}");
  EXPECT_EQ(refusal(gone), (std::pair<int, std::string>{404, "volume"}));
  EXPECT_NE(gone.body.find("evicted"), std::string::npos) << gone.body;
  // With the upload in use nothing can be evicted: the head no longer fits.
  SessionSpec spec = small_spec(64, 10);
  spec.volume = up["id"].get<std::string>();
  Collector c;
  SessionClient s(d.url(), spec, c.handlers());
  r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"head/head_ct_0051.mhd"})");
  EXPECT_EQ(r.status, 507) << r.body;
  EXPECT_NE(r.body.find("budget"), std::string::npos) << r.body;
  EXPECT_TRUE(c.wait([&] { return c.frames.size() >= 3; }))
      << "the session stalled after the refusal";
  EXPECT_LE(get_json(d.url(), "/healthz")["gpu_bytes"].get<double>(), 20.0 * (1 << 20));
}

TEST(Server, ALabelVolumeOnTheCtGridNamesItsVessels) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  // Labels 5 and 12 on the head CT's own grid, and a label volume on another grid.
  const Volume head = load_volume((data.root / "head" / "head_ct_0051.mhd").string());
  Volume labels = head;
  std::fill(labels.hu.begin(), labels.hu.end(), std::int16_t(0));
  for (std::size_t k = 0; k < labels.hu.size(); k += 997) labels.hu[k] = (k / 997) % 2 ? 5 : 12;
  write_volume(labels, (data.root / "head_labels.nii").string());
  Volume other = Phantom::thorax().voxelize(Phantom::grid({32, 32, 32}, glm::dvec3(0.0)));
  std::fill(other.hu.begin(), other.hu.end(), std::int16_t(1));
  write_volume(other, (data.root / "phantom_labels.nii").string());
  Daemon d({"--data-root", data.root.string()});

  auto r = http_request(d.url(), "POST", "/v1/volumes",
                        R"({"path":"head/head_ct_0051.mhd","labels":"head_labels.nii"})");
  ASSERT_EQ(r.status, 201) << r.body;
  const json v = json::parse(r.body);
  EXPECT_EQ(v["labels"], json::array({5, 12}));
  const auto wrong =
      http_request(d.url(), "POST", "/v1/volumes",
                   R"({"path":"head/head_ct_0051.mhd","labels":"phantom_labels.nii"})");
  EXPECT_EQ(refusal(wrong), (std::pair<int, std::string>{422, "labels"}));
  EXPECT_NE(wrong.body.find("does not match the CT"), std::string::npos) << wrong.body;
  EXPECT_EQ(
      refusal(http_request(d.url(), "POST", "/v1/volumes",
                           R"({"path":"head/head_ct_0051.mhd","labels":"../outside/secret.nii"})")),
      (std::pair<int, std::string>{403, "labels"}));

  // A names file beside a label volume names its vessels; one that lies is refused by name.
  EXPECT_TRUE(get_json(d.url(), "/v1/volumes/" + v["id"].get<std::string>() +
                                    "/vessels")["vessels"][0]["name"]
                  .is_null());
  for (const char* copy : {"named", "unknown", "notutf8", "outbound", "control", "huge", "fifo"})
    write_volume(labels, (data.root / (std::string(copy) + ".nii")).string());
  std::ofstream(data.root / "named.names.json") << R"({"5": "left renal artery", "12": "aorta"})";
  std::ofstream(data.root / "unknown.names.json") << R"({"5": "renal", "7": "not there"})";
  std::ofstream(data.root / "notutf8.names.json") << "{\"5\": \"bad \xc3\x28 byte\"}";
  std::ofstream(data.root / "control.names.json") << R"({"5": "line\nbreak"})";
  fs::create_symlink("/etc/passwd", data.root / "outbound.names.json");
  // Valid JSON, but padded past 64 KiB; and a FIFO, whose read would never end.
  std::ofstream(data.root / "huge.names.json")
      << "{\"5\": \"renal\"" << std::string(70 << 10, ' ') << "}";
  ASSERT_EQ(::mkfifo((data.root / "fifo.names.json").c_str(), 0600), 0);
  const auto named = http_request(d.url(), "POST", "/v1/volumes",
                                  R"({"path":"head/head_ct_0051.mhd","labels":"named.nii"})");
  ASSERT_EQ(named.status, 201) << named.body;
  const json axes = get_json(
      d.url(), "/v1/volumes/" + json::parse(named.body)["id"].get<std::string>() + "/vessels");
  ASSERT_EQ(axes["vessels"].size(), 2u);
  EXPECT_EQ(axes["vessels"][0]["name"], "left renal artery");
  EXPECT_EQ(axes["vessels"][1]["name"], "aorta");
  for (const auto& [copy, why] : std::vector<std::pair<std::string, std::string>>{
           {"unknown", "'7' is not one of the label volume's labels"},
           {"notutf8", "expected a JSON object"},
           {"control", "the name of label 5 must be 1 to 64 bytes of printable UTF-8"},
           {"outbound", "the names file leads outside the data root"},
           {"huge", "a names file is at most 64 KiB"},
           {"fifo", "the names file is not a regular file"}}) {
    const auto r =
        http_request(d.url(), "POST", "/v1/volumes",
                     R"({"path":"head/head_ct_0051.mhd","labels":")" + copy + R"(.nii"})");
    EXPECT_EQ(refusal(r), (std::pair<int, std::string>{422, "labels"})) << copy << ": " << r.body;
    EXPECT_NE(r.body.find(copy + ".names.json: " + why), std::string::npos) << r.body;
  }

  // What an operator may load: the volume files and no link (the names file's included).
  fs::create_symlink("/etc/passwd", data.root / "link.nii");
  const json files = get_json(d.url(), "/v1/files");
  EXPECT_EQ(files["truncated"], false);
  std::vector<std::string> paths;
  for (const auto& f : files["files"]) paths.push_back(f["path"]);
  EXPECT_NE(std::find(paths.begin(), paths.end(), "head/head_ct_0051.mhd"), paths.end()) << files;
  EXPECT_NE(std::find(paths.begin(), paths.end(), "named.nii"), paths.end()) << files;
  EXPECT_EQ(std::find(paths.begin(), paths.end(), "link.nii"), paths.end()) << files;
  EXPECT_EQ(std::find(paths.begin(), paths.end(), "escape.nii"), paths.end()) << files;
  EXPECT_NE(std::find(paths.begin(), paths.end(), "chest"), paths.end()) << files;  // .dcm files
  EXPECT_EQ(std::find(paths.begin(), paths.end(), "named.names.json"), paths.end()) << files;
  EXPECT_EQ(http_request(d.url(), "POST", "/v1/files", "{}").status, 405);

  // An injection may name the label map's vessels, and only those.
  Collector c;
  c.keep_payloads = false;
  SessionSpec spec = small_spec(64, 10);
  spec.volume = v["id"].get<std::string>();
  SessionClient s(d.url(), spec, c.handlers());
  const std::uint64_t good = s.send(injection(12, 3, 2));
  const std::uint64_t bad = s.send(injection(3, 3, 2));
  ASSERT_TRUE(c.wait([&] {
    int seen = 0;
    for (const auto& e : c.events) seen += e.seq == good || e.seq == bad;
    return seen >= 2;
  }));
  std::lock_guard lock(c.mutex);
  EXPECT_TRUE(std::any_of(c.events.begin(), c.events.end(),
                          [&](auto& e) { return e.seq == good && e.type == "ack"; }));
  for (const auto& e : c.events) {
    if (e.seq == good) {
      EXPECT_NE(e.type, "error") << e.message;
    }
    if (e.seq == bad) {
      EXPECT_EQ(e.type, "error");
      EXPECT_EQ(e.field, "label");
      EXPECT_NE(e.message.find("labels: 5, 12"), std::string::npos) << e.message;
    }
  }
}

TEST(Server, ALoadDoesNotStallTheFramesOfOtherSessions) {
  DataRoot data;
  if (!data.have_ct)
    GTEST_SKIP() << "real CT not found under " << data_dir() << "/ct (set FLUORO_DATA_DIR)";
  Daemon d({"--data-root", data.root.string()});
  Collector c;
  c.keep_payloads = false;
  SessionClient s(d.url(), small_spec(64, 20), c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 3; }));
  const double t0 = protocol::steady_seconds();
  const auto r = http_request(d.url(), "POST", "/v1/volumes", R"({"path":"chest"})");
  const double t1 = protocol::steady_seconds();
  ASSERT_EQ(r.status, 201) << r.body;
  std::lock_guard lock(c.mutex);
  double worst = 0;
  for (std::size_t k = 1; k < c.frames.size(); ++k)
    if (c.frames[k].received_s > t0 && c.frames[k].received_s < t1 + 0.2)
      worst = std::max(worst, c.frames[k].received_s - c.frames[k - 1].received_s);
  std::printf("68 MB DICOM loaded in %.2f s; longest frame gap meanwhile %.0f ms (50 ms period)\n",
              t1 - t0, worst * 1e3);
  // The read runs off the render thread and the upload in 4 MiB steps between frames; what is
  // left is the texture allocation, one GL call that llvmpipe spends ~2.8 ms per MiB on (about
  // 190 ms here: it zero-fills fresh pages). Frames go on around it.
  // A sanitized daemon (ThreadSanitizer: 5-15x slower) is only held to not stopping.
  EXPECT_LT(worst, std::getenv("FLUOROD") ? 2.0 : 0.5);
  EXPECT_GT(fps_of(c.frames, t0, t1), 14.0);
}

// The axes the server gives for the phantom's labels lie on the phantom's own cylinders: each
// cylinder's end points within a voxel of the reported line, the reported ends within a voxel
// of them along it, and the radius within 10 %. Labels that a later label overwrites where they
// meet (the phantom's labels are painted in order: 2 over 1 at the arch, 9 and 10 over 3 at the
// bifurcation...) lose an end cap or a chunk; that loss is what the wider tolerance of those ends
// allows, and the allowance is asserted too (it stays under two voxels).
TEST(Server, VesselAxesOfThePhantomLieOnItsCylinders) {
  Daemon d({"--phantom-dims", "128x128x118"});
  const VolumeGrid g = Phantom::grid({128, 128, 118}, glm::dvec3(0.0));
  const double voxel = std::max({g.spacing.x, g.spacing.y, g.spacing.z});  // 2.81 mm
  const auto r = http_request(d.url(), "GET", "/v1/volumes/phantom/vessels");
  ASSERT_EQ(r.status, 200) << r.body;
  const json j = json::parse(r.body);
  std::map<int, json> got;
  for (const json& v : j["vessels"]) got[v["label"].get<int>()] = v;
  int checked = 0;
  const Phantom phantom = Phantom::thorax();
  for (const Shape& s : phantom.shapes()) {
    if (s.label == 0) continue;
    ASSERT_TRUE(got.count(s.label)) << "label " << s.label << " (" << s.name << ") missing";
    const json& v = got[s.label];
    const glm::dvec3 axis = s.rotation[2];
    const glm::dvec3 a = s.centre - s.half_extent.z * axis, b = s.centre + s.half_extent.z * axis;
    auto point = [](const json& p) { return glm::dvec3(p[0], p[1], p[2]); };
    glm::dvec3 e0 = point(v["centreline"][0]), e1 = point(v["centreline"][1]);
    // The line's direction, then the phantom's ends' distances from the line.
    const glm::dvec3 u = glm::normalize(e1 - e0);
    auto off_line = [&](glm::dvec3 p) {
      const glm::dvec3 q = p - e0;
      return glm::length(q - glm::dot(q, u) * u);
    };
    const bool flipped = glm::length(e0 - b) < glm::length(e0 - a);
    if (flipped) std::swap(e0, e1);
    const double along0 = glm::length(e0 - a), along1 = glm::length(e1 - b);
    const double radius = v["radius_mm"].get<double>();
    std::printf(
        "label %2d %-17s %5d voxels  line off the axis %.2f / %.2f mm  ends off %.2f / %.2f mm  "
        "radius %.2f mm (phantom %.1f)\n",
        s.label, s.name.c_str(), v["voxels"].get<int>(), off_line(a), off_line(b), along0, along1,
        radius, s.half_extent.x);
    EXPECT_LT(off_line(a), voxel) << s.name;
    EXPECT_LT(off_line(b), voxel) << s.name;
    EXPECT_LT(std::max(along0, along1), 2 * voxel) << s.name;
    EXPECT_LT(std::min(along0, along1), voxel) << s.name;
    EXPECT_NEAR(radius, s.half_extent.x, 0.1 * s.half_extent.x) << s.name;
    // The ends run along the axis's largest LPS component (docs/PROTOCOL.md).
    int big = 0;
    for (int c = 1; c < 3; ++c)
      if (std::abs(u[c]) > std::abs(u[big])) big = c;
    EXPECT_GT(u[big], 0.0) << s.name;
    ++checked;
  }
  EXPECT_EQ(checked, 10);
  EXPECT_EQ(got.size(), 10u) << r.body;
}

// A volume without labels has no vessels to give: 404 naming the id and saying how to get them;
// grown vessels (label 1) have an axis as soon as they are grown.
TEST(Server, VesselsOfAVolumeWithoutLabelsAreRefusedUntilTheyAreGrown) {
  Daemon d({"--phantom-dims", "32x32x30"});
  const fs::path nii = scratch("vessels") / "phantom.nii";
  write_volume(Phantom::thorax().voxelize(Phantom::grid({64, 64, 60}, glm::dvec3(0.0))),
               nii.string());
  std::ifstream in(nii, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto r = http_request(d.url(), "POST", "/v1/volumes/upload?filename=phantom.nii", bytes,
                        "application/octet-stream");
  ASSERT_EQ(r.status, 201) << r.body;
  const std::string id = json::parse(r.body)["id"];
  r = http_request(d.url(), "GET", "/v1/volumes/" + id + "/vessels");
  EXPECT_EQ(refusal(r), (std::pair<int, std::string>{404, "id"}));
  EXPECT_NE(r.body.find("has no vessel labels"), std::string::npos) << r.body;
  r = http_request(d.url(), "GET", "/v1/volumes/nosuch/vessels");
  EXPECT_EQ(refusal(r), (std::pair<int, std::string>{404, "id"}));
  EXPECT_NE(r.body.find("no volume 'nosuch'"), std::string::npos) << r.body;
  EXPECT_EQ(http_request(d.url(), "DELETE", "/v1/volumes/phantom/vessels").status, 405);
  // Blood in the descending aorta is 50 HU, the tissue around it 40 HU.
  r = http_request(d.url(), "POST", "/v1/volumes/" + id + "/vessels",
                   R"({"seed_mm":[20,45,0],"hu_min":45,"hu_max":55})");
  ASSERT_EQ(r.status, 201) << r.body;
  r = http_request(d.url(), "GET", "/v1/volumes/" + id + "/vessels");
  ASSERT_EQ(r.status, 200) << r.body;
  const json v = json::parse(r.body)["vessels"];
  ASSERT_EQ(v.size(), 1u) << r.body;
  EXPECT_EQ(v[0]["label"], 1);
  EXPECT_GT(v[0]["voxels"].get<int>(), 100) << r.body;
}

// fluoro-trainer's path up the aorta, built from the server's axes (right iliac, descending
// aorta, arch, ascending aorta): it starts at the iliac's far end and ends at the aortic root,
// keeps every sample inside the phantom's own cylinders with room for the thickest catheter,
// and bends gently enough for the protocol's rules at every joint, a device's cut tip included.
TEST(Server, APathUpTheAortaStaysInsideTheVesselsAndBendsGently) {
  Daemon d({"--phantom-dims", "128x128x118"});
  const json j = get_json(d.url(), "/v1/volumes/phantom/vessels");
  std::map<int, trainer::VesselAxis> axes;
  for (const json& v : j["vessels"]) {
    trainer::VesselAxis a;
    a.label = v["label"];
    for (int c = 0; c < 3; ++c) {
      a.a[c] = v["centreline"][0][c];
      a.b[c] = v["centreline"][1][c];
    }
    a.radius_mm = v["radius_mm"];
    axes[a.label] = a;
  }
  const std::vector<int> labels = {9, 3, 2, 1};
  std::vector<trainer::VesselAxis> chain;
  for (int l : labels) chain.push_back(axes.at(l));
  const trainer::VesselPath path = trainer::vessel_path(chain);
  const auto& p = path.points;
  ASSERT_GT(p.size(), 300u);

  const Phantom phantom = Phantom::thorax();
  std::vector<Shape> vessels;
  for (const Shape& s : phantom.shapes())
    if (std::find(labels.begin(), labels.end(), s.label) != labels.end()) vessels.push_back(s);
  ASSERT_EQ(vessels.size(), 4u);
  auto to_glm = [](trainer::Vec3 v) { return glm::dvec3(v[0], v[1], v[2]); };
  // Clearance: how far inside the roomiest of the four cylinders a point lies (negative: out).
  auto clearance = [&](trainer::Vec3 q) {
    double best = -1e9;
    for (const Shape& s : vessels) {
      const glm::dvec3 l = glm::transpose(s.rotation) * (to_glm(q) - s.centre);
      const double wall = s.half_extent.x - std::hypot(l.x, l.y);
      const double cap = s.half_extent.z - std::abs(l.z);
      best = std::max(best, std::min(wall, cap + s.half_extent.x));  // joints overlap the caps
    }
    return best;
  };
  const glm::dvec3 iliac_end(-30, 30, -158), root(0, -25, 10);
  double worst_clearance = 1e9, worst_turn = 0, worst_rule = 0, min_step = 1e9, max_step = 0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    worst_clearance = std::min(worst_clearance, clearance(p[i]));
    if (i + 1 < p.size()) {
      const double step = trainer::norm(p[i + 1] - p[i]);
      min_step = std::min(min_step, step);
      max_step = std::max(max_step, step);
    }
  }
  // The bend rule of docs/PROTOCOL.md for a 1.4 mm-radius tube, on whole paths and on cut ones.
  auto check_rules = [&](const std::vector<trainer::Vec3>& q) {
    auto turn = [&](std::size_t i) {  // at joint i (0 at the ends)
      if (i == 0 || i + 1 >= q.size()) return 0.0;
      return std::acos(std::clamp(
          trainer::dot(trainer::unit(q[i] - q[i - 1]), trainer::unit(q[i + 1] - q[i])), -1.0, 1.0));
    };
    for (std::size_t i = 0; i + 1 < q.size(); ++i) {
      worst_turn = std::max(worst_turn, turn(i));
      const double need =
          trainer::kMaxTubeRadiusMm * (std::tan(turn(i) / 2) + std::tan(turn(i + 1) / 2));
      worst_rule = std::max(worst_rule, need / trainer::norm(q[i + 1] - q[i]));
    }
  };
  check_rules(p);
  std::size_t cuts = 0;
  for (double tip = 3.0; tip < path.length_mm; tip += 7.37, ++cuts) {
    const auto q = trainer::path_between(path, 0.0, tip);
    ASSERT_GE(q.size(), 2u) << tip;
    check_rules(q);
    // The cut's tip lies on the path at arc length `tip` (the samples step_mm apart).
    const double x = tip / path.step_mm;
    const auto i = std::size_t(x);
    const trainer::Vec3 want = p[i] + (x - double(i)) * (p[i + 1] - p[i]);
    EXPECT_LT(trainer::norm(q.back() - want), 1e-9) << tip;
    EXPECT_LT(trainer::norm(q.front() - p.front()), 1e-9) << tip;
    EXPECT_GE(trainer::norm(q.back() - q[q.size() - 2]), 0.5 * path.step_mm - 1e-9) << tip;
  }
  std::printf(
      "path: %zu points, %.3f mm, steps %.3f-%.3f mm, fillets %.3f / %.3f / %.3f mm; clearance "
      ">= %.2f mm; sharpest joint %.2f deg; bend rule at most %.3f of a segment (%zu cuts)\n",
      p.size(), path.length_mm, min_step, max_step, path.fillet_mm.at(0), path.fillet_mm.at(1),
      path.fillet_mm.at(2), worst_clearance, worst_turn * 180 / M_PI, worst_rule, cuts);
  EXPECT_LT(glm::length(to_glm(p.front()) - iliac_end), 3.0);
  EXPECT_LT(glm::length(to_glm(p.back()) - root), 3.0);
  EXPECT_GT(path.length_mm, 400.0);
  EXPECT_LT(path.length_mm, 430.0);
  EXPECT_GT(min_step, 0.99 * path.step_mm);  // chords of arcs of R >= 14 mm
  EXPECT_LE(max_step, path.step_mm + 1e-9);
  EXPECT_NEAR(path.step_mm, 1.0, 0.01);
  EXPECT_GT(worst_clearance, trainer::kMaxTubeRadiusMm);
  EXPECT_LT(worst_turn, 5.0 * M_PI / 180);
  EXPECT_LT(worst_rule, 1.0);
  ASSERT_EQ(path.fillet_mm.size(), 3u);
  // The page builds the same path in JS (client-demo/web/vessels.js); tests/browser/page.test.mjs
  // pins the same numbers, so the two constructions cannot drift apart unnoticed.
  EXPECT_NEAR(path.length_mm, 420.101, 0.002);
  EXPECT_NEAR(path.fillet_mm[0], 14.765, 0.002);
  EXPECT_NEAR(path.fillet_mm[1], 19.446, 0.002);
  EXPECT_NEAR(path.fillet_mm[2], 20.987, 0.002);
  // Refused chains name the labels: a vessel that turns straight back, one of no length.
  trainer::VesselAxis back = chain[1];
  back.label = 42;
  std::swap(back.a, back.b);
  back.a = back.a + trainer::Vec3{1, 0, 0};
  EXPECT_THROW(trainer::vessel_path({chain[1], back}), std::invalid_argument);
  trainer::VesselAxis dot = chain[0];
  dot.b = dot.a;
  try {
    trainer::vessel_path({dot, chain[1]});
    ADD_FAILURE() << "a zero-length vessel was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("label 9"), std::string::npos) << e.what();
  }
}

// fluoro-trainer --devices end to end: a catheter and a wire up the phantom's aorta at 250 Hz
// (FLDP), the wire out, an injection through the catheter. Its own checks make it exit 0 (no
// error event, every frame with its tips event, each tip within 0.05 px of the trainer's own
// projection); here its numbers are read back and bounded too.
TEST(Clients, TrainerDrivesACatheterAndWireUpTheAorta) {
  Daemon d({"--phantom-dims", "128x128x118"});  // the iliacs inside (the default is 64^3)
  const std::string cmd = std::string(TRAINER_PATH) + " --url " + d.url() +
                          " --devices --duration 6 --size 128x128 --fps 20 2>&1";
  std::FILE* out = ::popen(cmd.c_str(), "r");
  ASSERT_NE(out, nullptr);
  std::string text;
  char buf[512];
  while (std::fgets(buf, sizeof buf, out)) text += buf;
  const int status = ::pclose(out);
  std::printf("%s", text.c_str());
  EXPECT_EQ(WEXITSTATUS(status), 0) << cmd;
  // The lines it prints (client-demo/trainer/main.cpp), read back.
  auto line = [&](const std::string& start) {
    const auto at = text.find("\n" + start);
    return at == std::string::npos ? std::string() : text.substr(at + 1, text.find('\n', at + 1));
  };
  unsigned long long updates = 0;
  double hz = 0, fps = 0, p50 = 1, worst = 1;
  std::size_t frames = 0, tips = 0;
  EXPECT_EQ(std::sscanf(line("device updates sent").c_str(),
                        "device updates sent %llu (%lf Hz while moving", &updates, &hz),
            2)
      << text;
  EXPECT_EQ(
      std::sscanf(line("frames received").c_str(), "frames received %zu, %lf fps", &frames, &fps),
      2)
      << text;
  EXPECT_EQ(std::sscanf(line("tip pixel error").c_str(),
                        "tip pixel error p50 %lf px, max %lf px (%zu tips", &p50, &worst, &tips),
            3)
      << text;
  EXPECT_GT(hz, 200.0) << "the 250 Hz device loop fell behind";
  // 20 fps asked: what the render time allows of it (this machine's speed, not a claim).
  const double render_s =
      metric(d.url(), "fluoro_render_seconds_sum") / metric(d.url(), "fluoro_render_seconds_count");
  EXPECT_GT(fps, 0.7 * std::min(20.0, 1.0 / render_s)) << "mean render " << render_s * 1e3 << " ms";
  EXPECT_GT(tips, frames) << "two devices most of the time: more tips than frames";
  EXPECT_LE(worst, 0.05);
  EXPECT_NE(text.find("injection echoed     yes"), std::string::npos) << text;
}

}  // namespace
}  // namespace fluoro::test
