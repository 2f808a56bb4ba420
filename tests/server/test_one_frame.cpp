// One simulation, one frame (sim/frame.h): the same spec gives the same image three ways, a
// session's third float32 frame, POST /v1/render?frame=3 and `fluoro render --spec --frame 3`:
// plain, with the detector effects, with a catheter and a wire, and with the polychromatic
// beam through copper; with a noise seed, noisy frames agree too. Before the frame function
// the one-shot render dropped the effects (24 % rel-RMS from the session's frame) and the CLI
// could not take a spec at all.
#include <cmath>
#include <cstdlib>
#include <fstream>

#include "fluoro/renderer/image_io.h"
#include "support/daemon.h"
#include "support/devices.h"

namespace fluoro::test {
namespace {

double rel_rms(const std::vector<float>& a, const std::vector<float>& ref) {
  double d = 0, n = 0;
  for (std::size_t k = 0; k < ref.size(); ++k) {
    d += (double(a[k]) - ref[k]) * (double(a[k]) - ref[k]);
    n += double(ref[k]) * ref[k];
  }
  return std::sqrt(d / n);
}

// Frame `number` of a session of `spec` (float32), as it streamed.
std::vector<float> session_frame(const Daemon& d, const SessionSpec& spec, std::uint64_t number) {
  Collector c;
  SessionClient s(d.url(), spec, c.handlers());
  std::vector<float> out;
  EXPECT_TRUE(c.wait(
      [&] {
        for (const auto& f : c.frames)
          if (f.header.frame == number) {
            out = floats(f.payload);
            return true;
          }
        return false;
      },
      20s))
      << "no frame " << number;
  return out;
}

std::vector<float> one_shot(const Daemon& d, const SessionSpec& spec, std::uint64_t number) {
  const auto r = http_request(d.url(), "POST", "/v1/render?frame=" + std::to_string(number),
                              protocol::to_json(spec));
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.header("X-Fluoro-Frame"), std::to_string(number));
  return floats(std::vector<std::uint8_t>(r.body.begin(), r.body.end()));
}

// `fluoro render --spec` on the daemon's phantom (128 x 128 x 118, fluorod's default).
std::vector<float> cli_frame(const SessionSpec& spec, std::uint64_t number,
                             const std::string& name) {
  const fs::path dir = scratch("one_frame");
  const fs::path spec_file = dir / (name + ".json"), out = dir / (name + ".tif");
  std::ofstream(spec_file) << protocol::to_json(spec);
  const std::string cmd =
      std::string(FLUORO_CLI_PATH) + " render --phantom --dims 128x128x118 --spec " +
      spec_file.string() + " --quantity line-integral --frame " + std::to_string(number) +
      " --out " + out.string() + " > " + (dir / (name + ".log")).string() + " 2>&1";
  EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
  const Image img = read_image(out.string());
  return std::vector<float>(img.px.begin(), img.px.end());
}

TEST(OneFrame, ASpecGivesTheSameImageInASessionAOneShotRenderAndTheCli) {
  Daemon d({});
  SessionSpec plain = small_spec(96, 5, protocol::PixelFormat::float32);
  plain.pose.primary_deg = 25;
  plain.pose.secondary_deg = -10;
  SessionSpec effects = plain;
  effects.effects.blur_px = 1.5;
  effects.effects.scatter = true;
  effects.effects.grid = true;
  effects.effects.collimation = std::array<double, 4>{0.1, 0.05, 0.12, 0};
  SessionSpec devices = effects;
  devices.devices =
      std::vector<protocol::Device>{catheter(up_the_aorta(-120, 40)), wire(up_the_aorta(-120, 20))};
  SessionSpec copper = devices;
  copper.beam.polychromatic = true;
  copper.beam.cu_mm = 0.3;
  SessionSpec noisy = effects;
  noisy.effects.noise = true;
  noisy.effects.noise_seed = 20261223;
  std::vector<float> plain_image;
  for (const auto& [name, spec] :
       std::vector<std::pair<std::string, SessionSpec>>{{"plain", plain},
                                                        {"effects", effects},
                                                        {"devices", devices},
                                                        {"copper", copper},
                                                        {"noisy", noisy}}) {
    SCOPED_TRACE(name);
    const auto streamed = session_frame(d, spec, 3);
    const auto once = one_shot(d, spec, 3);
    const auto cli = cli_frame(spec, 3, name);
    ASSERT_EQ(streamed.size(), 96u * 96u);
    ASSERT_EQ(once.size(), streamed.size());
    ASSERT_EQ(cli.size(), streamed.size());
    const double to_once = rel_rms(once, streamed), to_cli = rel_rms(cli, streamed);
    std::printf("%-8s one-shot %.2e, CLI %.2e rel-RMS from the session's third frame\n",
                name.c_str(), to_once, to_cli);
    EXPECT_LT(to_once, 1e-4);
    EXPECT_LT(to_cli, 1e-4);
    if (name == "plain") plain_image = streamed;
    // Each spec's image is its own: the effects, devices and beam all show.
    if (name != "plain") {
      EXPECT_GT(rel_rms(streamed, plain_image), 1e-2);
    }
  }
  // A seed draws frame n's noise: another frame number, other noise.
  EXPECT_GT(rel_rms(one_shot(d, noisy, 4), one_shot(d, noisy, 3)), 1e-3);
}

TEST(OneFrame, AOneShotRefusesWhatNeedsASessionAndABadFrameNumber) {
  Daemon d({});
  SessionSpec dsa = small_spec(32, 5, protocol::PixelFormat::float32);
  dsa.subtraction = protocol::Subtraction::dsa;
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/render", protocol::to_json(dsa))),
            (std::pair<int, std::string>{400, "subtraction"}));
  SessionSpec filtered = small_spec(32, 5, protocol::PixelFormat::float32);
  filtered.effects.temporal_filter = 0.5;
  EXPECT_EQ(refusal(http_request(d.url(), "POST", "/v1/render", protocol::to_json(filtered))),
            (std::pair<int, std::string>{400, "effects.temporal_filter"}));
  for (const char* bad : {"0", "-3", "1.5", "nan", "1e30", "x"})
    EXPECT_EQ(refusal(http_request(d.url(), "POST", std::string("/v1/render?frame=") + bad,
                                   R"({"detector":{"cols":16,"rows":16}})")),
              (std::pair<int, std::string>{400, "frame"}))
        << bad;
  // What only says when frames go out is taken and means nothing for one image.
  SessionSpec pedal = small_spec(32, 5, protocol::PixelFormat::float32);
  pedal.pedal = true;
  pedal.record = true;
  pedal.stream = protocol::StreamMode::pedal;
  EXPECT_EQ(http_request(d.url(), "POST", "/v1/render", protocol::to_json(pedal)).status, 200);
}

// The recursive filter runs over a run: a session's frames 1..4 are the CLI's sweep of four
// frames at the same pose, frame by frame, and the filter shows (the noise falls).
TEST(OneFrame, ATemporallyFilteredSessionIsTheCliSweepFrameByFrame) {
  Daemon d({});
  SessionSpec spec = small_spec(96, 5, protocol::PixelFormat::float32);
  spec.pose.primary_deg = 25;
  spec.effects.noise = true;
  spec.effects.noise_seed = 20261224;
  spec.effects.temporal_filter = 0.75;
  Collector c;
  SessionClient session(d.url(), spec, c.handlers());
  ASSERT_TRUE(c.wait([&] { return c.frames.size() >= 4; }, 20s)) << c.frames.size();
  const fs::path dir = scratch("one_frame");
  const fs::path spec_file = dir / "filtered.json", out = dir / "filtered.tif";
  std::ofstream(spec_file) << protocol::to_json(spec);
  const std::string cli = std::string(FLUORO_CLI_PATH) +
                          " render --phantom --dims 128x128x118 --spec " + spec_file.string() +
                          " --quantity line-integral --frame 1";
  const std::string log = " > " + (dir / "filtered.log").string() + " 2>&1";
  // One frame alone cannot be filtered: the CLI says so (exit 2, a usage error).
  EXPECT_EQ(WEXITSTATUS(std::system((cli + " --out " + out.string() + log).c_str())), 2);
  ASSERT_EQ(std::system((cli + " --sweep 25:25:4 --out " + out.string() + log).c_str()), 0);
  std::vector<float> first;
  for (int k = 0; k < 4; ++k) {
    SCOPED_TRACE(k + 1);
    // Every frame reached the encoder (a frame superseded there would leave the filter's
    // history short of it): the numbers run 1, 2, 3, 4.
    ASSERT_EQ(c.frames[std::size_t(k)].header.frame, std::uint64_t(k + 1));
    const auto streamed = floats(c.frames[std::size_t(k)].payload);
    char name[32];
    std::snprintf(name, sizeof name, "filtered_%03d.tif", k);
    const Image swept = read_image((dir / name).string());
    const std::vector<float> cli_frame(swept.px.begin(), swept.px.end());
    ASSERT_EQ(cli_frame.size(), streamed.size());
    EXPECT_LT(rel_rms(cli_frame, streamed), 1e-4);
    if (k == 0) first = streamed;
  }
  // The fourth frame's grain against the first's (unfiltered): the filter's
  // sqrt(w^6 + (1 - w^6) (1 - w) / (1 + w)) = 0.54 for w = 0.75 three frames on, over the
  // pixels' differences from the noise-free frame a one-shot render gives.
  SessionSpec clean = spec;
  clean.effects.noise = false;
  clean.effects.temporal_filter = 0;
  const auto truth = one_shot(d, clean, 4);
  auto grain = [&](const std::vector<float>& img) {
    double ss = 0;
    for (std::size_t k = 0; k < img.size(); ++k) ss += (img[k] - truth[k]) * (img[k] - truth[k]);
    return std::sqrt(ss / double(img.size()));
  };
  const double ratio = grain(floats(c.frames[3].payload)) / grain(first);
  const double w6 = std::pow(0.75, 6);
  std::printf("grain of frame 4 / frame 1: %.3f (predicted %.3f)\n", ratio,
              std::sqrt(w6 + (1 - w6) * 0.25 / 1.75));
  EXPECT_NEAR(ratio, std::sqrt(w6 + (1 - w6) * 0.25 / 1.75), 0.05);
}

}  // namespace
}  // namespace fluoro::test
