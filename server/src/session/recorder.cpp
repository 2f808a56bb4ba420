#include "recorder.h"

#include <algorithm>
#include <ctime>

#include "fluoro/renderer/image_io.h"

namespace fluoro::server {

bool RecordingBudget::take(std::int64_t n) {
  std::int64_t now = used.load();
  do {
    if (now + n > cap) return false;
  } while (!used.compare_exchange_weak(now, now + n));
  return true;
}

struct Recorder::Stored {
  int number = 0;
  std::uint64_t take = 0;
  dicom::Run run;  // frames kept in frame-number order
  std::vector<std::uint64_t> numbers;
  std::chrono::system_clock::time_point first_captured;
  DisplayOptions display;       // the window fixed at the first frame
  double kerma0 = 0, dap0 = 0;  // the totals before the first frame's pulse
  std::int64_t bytes = 0;
  bool truncated = false;
  protocol::Subtraction subtraction = protocol::Subtraction::off;
  std::vector<std::uint64_t> mask_numbers;  // each mask's frame number, in order
};

Recorder::~Recorder() {
  for (const auto& r : runs_) budget_->give(r->bytes);
}

namespace {

std::string utc(std::chrono::system_clock::time_point t, const char* fmt, bool micros) {
  const std::time_t s = std::chrono::system_clock::to_time_t(t);
  std::tm tm{};
  gmtime_r(&s, &tm);
  char buf[64];
  std::strftime(buf, sizeof buf, fmt, &tm);
  std::string out = buf;
  if (micros) {
    const auto us =
        std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count() %
        1000000;
    char frac[16];
    std::snprintf(frac, sizeof frac, ".%06lld", static_cast<long long>(us));
    out += frac;
  }
  return out;
}

// The masks as DICOM wants them: each from its frame to the frame before the next mask.
std::vector<dicom::Mask> masks_of(const std::vector<std::uint64_t>& numbers,
                                  const std::vector<std::uint64_t>& masks) {
  std::vector<dicom::Mask> out;
  for (std::uint64_t m : masks) {
    const auto at = std::find(numbers.begin(), numbers.end(), m);
    if (at == numbers.end()) continue;
    const int k = int(at - numbers.begin()) + 1;
    if (!out.empty()) out.back().last = k - 1;
    out.push_back({k, k, int(numbers.size())});
  }
  return out;
}

}  // namespace

void Recorder::add(const FrameIn& f) {
  const SessionState& s = *f.s;
  const int cols = s.detector.cols, rows = s.detector.rows;
  const std::int64_t frame_bytes = std::int64_t(cols) * rows * 2;
  std::lock_guard lock(mutex_);
  std::shared_ptr<Stored> r = runs_.empty() ? nullptr : runs_.back();
  if (r && f.s->take < r->take) return;  // a late frame of a run already closed
  if (!r || r->take != s.take) {
    r = std::make_shared<Stored>();
    r->number = next_run_++;
    r->take = s.take;
    r->first_captured = f.captured;
    r->subtraction = s.subtraction;
    r->display.radiograph = s.radiograph;
    const DisplayWindow w = display_window(*f.native, {s.radiograph, 16, f.window_lo, f.window_hi});
    r->display.window_lo = w.lo;
    r->display.window_hi = w.hi;
    r->kerma0 = f.air_kerma_mgy - f.pulse_kerma_mgy;
    r->dap0 = f.dap_gy_cm2 - f.pulse_dap_gy_cm2;
    dicom::Run& d = r->run;
    d.cols = cols;
    d.rows = rows;
    d.radiograph = s.radiograph;
    d.window_lo = w.lo;
    d.window_hi = w.hi;
    d.pixel_spacing_mm[0] = s.detector.height_mm / rows;
    d.pixel_spacing_mm[1] = s.detector.width_mm / cols;
    d.sid_mm = s.pose.sid_mm;
    d.sod_mm = s.pose.sod_mm;
    d.table_mm = {s.pose.table_mm.x, s.pose.table_mm.y, s.pose.table_mm.z};
    d.u = {f.projection->u.x, f.projection->u.y, f.projection->u.z};
    d.v = {f.projection->v.x, f.projection->v.y, f.projection->v.z};
    d.collimation[0] = s.collimation.left;
    d.collimation[1] = s.collimation.right;
    d.collimation[2] = s.collimation.top;
    d.collimation[3] = s.collimation.bottom;
    d.kvp = s.tube.kvp;
    d.ma = s.tube.ma;
    d.pulse_ms = s.tube.pulse_ms;
    d.al_mm = s.tube.al_mm;
    d.cu_mm = s.tube.cu_mm;
    d.grid = s.grid;
    d.fps = s.fps;
    d.date = utc(f.captured, "%Y%m%d", false);
    d.time = utc(f.captured, "%H%M%S", true);
    d.series_number = r->number;
    d.description =
        std::string(s.subtraction == protocol::Subtraction::dsa ? "DSA run " : "Fluoroscopy run ") +
        std::to_string(r->number);
    if (s.subtraction == protocol::Subtraction::roadmap) d.description += " (roadmap on screen)";
    runs_.push_back(r);
    while (runs_.size() > kMaxRuns) {
      budget_->give(runs_.front()->bytes);
      runs_.pop_front();
    }
  }
  if (r->truncated) return;
  // Room for the frame: this session's oldest finished runs go first.
  while (!budget_->take(frame_bytes)) {
    if (runs_.front() == r) {
      r->truncated = true;
      return;
    }
    budget_->give(runs_.front()->bytes);
    runs_.pop_front();
  }
  r->bytes += frame_bytes;
  Image display = display_image(*f.native, r->display);
  dicom::RunFrame out;
  out.pixels = std::make_shared<const std::vector<std::uint16_t>>(display_u16(display));
  out.time_ms = std::chrono::duration<double, std::milli>(f.captured - r->first_captured).count();
  out.primary_deg = s.pose.primary_deg;
  out.secondary_deg = s.pose.secondary_deg;
  const auto at = std::upper_bound(r->numbers.begin(), r->numbers.end(), f.number);
  const auto k = at - r->numbers.begin();
  r->numbers.insert(at, f.number);
  r->run.frames.insert(r->run.frames.begin() + k, std::move(out));
  if (f.mask) {
    r->mask_numbers.push_back(f.number);
    std::sort(r->mask_numbers.begin(), r->mask_numbers.end());
  }
  r->run.contrast = r->run.contrast || f.contrast;
  // The totals only grow: the latest frame's are the run's end.
  r->run.air_kerma_mgy = std::max(r->run.air_kerma_mgy, f.air_kerma_mgy - r->kerma0);
  r->run.dap_gy_cm2 = std::max(r->run.dap_gy_cm2, f.dap_gy_cm2 - r->dap0);
  if (r->subtraction == protocol::Subtraction::dsa)
    r->run.masks = masks_of(r->numbers, r->mask_numbers);
}

std::vector<Recorder::Summary> Recorder::list() const {
  std::lock_guard lock(mutex_);
  std::vector<Summary> out;
  for (const auto& r : runs_) {
    Summary m;
    m.run = r->number;
    m.take = r->take;
    m.started = utc(r->first_captured, "%Y-%m-%dT%H:%M:%S", false) + "Z";
    m.frames = int(r->run.frames.size());
    m.duration_s = r->run.frames.empty() ? 0 : r->run.frames.back().time_ms / 1000;
    m.subtraction = r->subtraction;
    m.masks = int(r->run.masks.size());
    m.cols = r->run.cols;
    m.rows = r->run.rows;
    m.air_kerma_mgy = r->run.air_kerma_mgy;
    m.dap_gy_cm2 = r->run.dap_gy_cm2;
    m.bytes = r->bytes;
    m.truncated = r->truncated;
    out.push_back(m);
  }
  return out;
}

std::optional<dicom::Run> Recorder::run(int number) const {
  std::lock_guard lock(mutex_);
  for (const auto& r : runs_)
    if (r->number == number && !r->run.frames.empty()) return r->run;
  return std::nullopt;
}

}  // namespace fluoro::server
