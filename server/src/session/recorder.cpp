#include "recorder.h"

#include <algorithm>
#include <ctime>

#include "fluoro/renderer/image_io.h"
#include "run_store.h"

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
  dicom::Run run;  // frames kept in frame-number order; their times set on export
  std::vector<std::uint64_t> numbers;
  std::vector<std::chrono::system_clock::time_point> captured;
  std::chrono::system_clock::time_point first_captured;  // the earliest frame's
  DisplayOptions display;       // the window fixed at the first frame to arrive
  double kerma0 = 0, dap0 = 0;  // the totals before the earliest frame's pulse
  double kerma1 = 0, dap1 = 0;  // after the latest's
  std::int64_t bytes = 0;
  bool truncated = false;
  protocol::Subtraction subtraction = protocol::Subtraction::off;
  std::vector<std::uint64_t> mask_numbers;  // each mask's frame number, sorted
  // With a store: the frames' pixels are in the spool (run.frames' are null), frame k in slot
  // slots[k], the slots in the order the frames came.
  std::unique_ptr<RunStore::Spool> spool;
  std::vector<std::uint32_t> slots;
  // When settle() first saw its take ended.
  std::optional<std::chrono::steady_clock::time_point> ended;
};

Recorder::Recorder(std::shared_ptr<RecordingBudget> budget, dicom::Identity identity,
                   std::shared_ptr<RunStore> store, std::string session, int runs_before)
    : budget_(std::move(budget)),
      store_(std::move(store)),
      session_(std::move(session)),
      identity_(std::move(identity)),
      next_run_(runs_before + 1) {
  if (identity_.study_uid.empty()) identity_.study_uid = dicom::new_uid();
}

// The session is gone, and no frame comes any more: its spooled runs go to the store to keep.
Recorder::~Recorder() {
  for (const auto& r : runs_) hand_over(*r);
  if (store_) store_->ended(session_);
}

bool Recorder::hand_over(Stored& r) {
  if (r.spool && !r.run.frames.empty()) {
    try {
      store_->finish(session_, exported(r), r.slots, std::move(r.spool), r.bytes);
      return true;   // the store gives the bytes back once written
    } catch (...) {  // memory for the hand-over: the run goes, its spool removed
    }
  }
  budget_->give(r.bytes);
  return false;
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
    const auto at = std::lower_bound(numbers.begin(), numbers.end(), m);
    if (at == numbers.end() || *at != m) continue;
    const int k = int(at - numbers.begin()) + 1;
    if (!out.empty()) out.back().last = k - 1;
    out.push_back({k, k, int(numbers.size())});
  }
  return out;
}

// Capacity for one more element (doubling), so that the inserts after it cannot throw.
template <class V>
void room_for_one(V& v) {
  if (v.size() == v.capacity()) v.reserve(std::max<std::size_t>(16, 2 * v.size()));
}

}  // namespace

Recorder::Summary Recorder::summary(const Stored& r) {
  Summary m;
  m.run = r.number;
  m.take = r.take;
  m.started = utc(r.first_captured, "%Y-%m-%dT%H:%M:%S", false) + "Z";
  m.frames = int(r.run.frames.size());
  m.duration_s =
      r.captured.empty()
          ? 0
          : std::chrono::duration<double>(r.captured.back() - r.captured.front()).count();
  m.subtraction = r.subtraction;
  m.masks = int(masks_of(r.numbers, r.mask_numbers).size());
  m.cols = r.run.cols;
  m.rows = r.run.rows;
  m.air_kerma_mgy = r.captured.empty() ? 0 : r.kerma1 - r.kerma0;
  m.dap_gy_cm2 = r.captured.empty() ? 0 : r.dap1 - r.dap0;
  m.bytes = r.bytes;
  m.truncated = r.truncated;
  m.series_uid = r.run.series_uid;
  m.sop_uid = r.run.sop_uid;
  if (!r.run.frames.empty()) {
    m.primary_first_deg = r.run.frames.front().primary_deg;
    m.primary_last_deg = r.run.frames.back().primary_deg;
    m.secondary_first_deg = r.run.frames.front().secondary_deg;
    m.secondary_last_deg = r.run.frames.back().secondary_deg;
  }
  return m;
}

void Recorder::add(const FrameIn& f) {
  const sim::SessionState& s = *f.s;
  const int cols = s.detector.cols, rows = s.detector.rows;
  const std::int64_t frame_bytes = std::int64_t(cols) * rows * 2;
  std::shared_ptr<Stored> r;
  DisplayOptions display;
  {
    std::lock_guard lock(mutex_);
    r = runs_.empty() ? nullptr : runs_.back();
    if (r && s.take < r->take) return;  // a late frame of a run already closed
    if (settled_take_ != 0 && s.take <= settled_take_) return;  // or already in the store
    if (!r || r->take != s.take) {
      r = std::make_shared<Stored>();
      r->number = next_run_++;
      r->take = s.take;
      r->first_captured = f.captured;
      r->subtraction = s.subtraction;
      const DisplayWindow w =
          display_window(*f.native, {s.display.radiograph, 16, f.window_lo, f.window_hi});
      r->display = {s.display.radiograph, 16, w.lo, w.hi};
      r->kerma0 = f.air_kerma_mgy - f.pulse_kerma_mgy;
      r->dap0 = f.dap_gy_cm2 - f.pulse_dap_gy_cm2;
      r->run = sim::run_header(s, *f.projection, w.lo, w.hi);
      dicom::Run& d = r->run;
      d.series_number = r->number;
      d.series_uid = dicom::new_uid();
      d.sop_uid = dicom::new_uid();
      d.identity = identity_;
      d.description =
          std::string(s.subtraction == protocol::Subtraction::dsa ? "DSA run "
                                                                  : "Fluoroscopy run ") +
          std::to_string(r->number);
      if (s.subtraction == protocol::Subtraction::roadmap) d.description += " (roadmap on screen)";
      if (!runs_.empty() && runs_.back()->spool) runs_.back()->spool->release();
      runs_.push_back(r);
      while (runs_.size() > kMaxRuns) drop_oldest();
      if (store_) {
        try {
          r->spool = store_->spool(session_, r->number, std::size_t(frame_bytes));
        } catch (...) {  // no file for it (a full disk, no permission): it keeps no frame
          r->truncated = true;
          store_->count_write_error();
          throw;
        }
      }
    }
    if (r->truncated) return;
    display = r->display;
  }
  // The 16-bit image outside the lock: list() and the downloads do not wait for it.
  auto pixels = std::make_shared<const std::vector<std::uint16_t>>(
      display_u16(display_image(*f.native, display)));
  std::lock_guard lock(mutex_);
  if (std::find(runs_.begin(), runs_.end(), r) == runs_.end() || r->truncated) return;
  if (r->run.frames.size() >= std::size_t(dicom::kMaxRunFrames)) {  // what one XA file holds
    r->truncated = true;
    return;
  }
  // Room for the frame: this session's oldest finished runs go first, but only when that makes
  // room (other sessions may hold the rest of the budget).
  std::int64_t others = 0;
  for (const auto& o : runs_)
    if (o != r) others += o->bytes;
  while (!budget_->take(frame_bytes)) {
    if (store_ && store_->evict_oldest()) continue;  // the oldest file first (this one's too)
    if (runs_.front() == r || budget_->used.load() - others + frame_bytes > budget_->cap) {
      r->truncated = true;
      return;
    }
    others -= runs_.front()->bytes;
    drop_oldest();
  }
  dicom::RunFrame out;
  // A spooled frame's slot is its own (slots are never reused): the frames' count so far.
  const auto slot = std::uint32_t(r->slots.size());
  if (r->spool) {
    try {
      r->spool->write(slot, *pixels);
    } catch (...) {  // a full disk: the run ends here, the stream goes on
      budget_->give(frame_bytes);
      r->truncated = true;
      store_->count_write_error();
      throw;
    }
  } else {
    out.pixels = std::move(pixels);
  }
  r->bytes += frame_bytes;
  out.primary_deg = s.pose.primary_deg;
  out.secondary_deg = s.pose.secondary_deg;
  const auto k =
      std::upper_bound(r->numbers.begin(), r->numbers.end(), f.number) - r->numbers.begin();
  room_for_one(r->run.frames);
  room_for_one(r->numbers);
  room_for_one(r->captured);
  if (r->spool) room_for_one(r->slots);
  if (f.mask) room_for_one(r->mask_numbers);
  // Nothing below allocates: the four stay in step.
  r->run.frames.insert(r->run.frames.begin() + k, std::move(out));
  r->numbers.insert(r->numbers.begin() + k, f.number);
  r->captured.insert(r->captured.begin() + k, f.captured);
  if (r->spool) r->slots.insert(r->slots.begin() + k, slot);
  if (f.mask)
    r->mask_numbers.insert(
        std::upper_bound(r->mask_numbers.begin(), r->mask_numbers.end(), f.number), f.number);
  r->first_captured = std::min(r->first_captured, f.captured);
  r->run.contrast = r->run.contrast || f.contrast;
  // The totals only grow: the earliest frame's start and the latest frame's end.
  r->kerma0 = std::min(r->kerma0, f.air_kerma_mgy - f.pulse_kerma_mgy);
  r->dap0 = std::min(r->dap0, f.dap_gy_cm2 - f.pulse_dap_gy_cm2);
  r->kerma1 = std::max(r->kerma1, f.air_kerma_mgy);
  r->dap1 = std::max(r->dap1, f.dap_gy_cm2);
}

void Recorder::settle(std::uint64_t take, bool recording, std::chrono::steady_clock::time_point now,
                      std::chrono::steady_clock::duration grace) {
  if (!store_) return;
  std::lock_guard lock(mutex_);
  for (const auto& r : runs_)
    if (!r->ended && !(recording && r->take == take)) r->ended = now;
  // Oldest first: a take after one still open is not handed over before it.
  while (!runs_.empty() && runs_.front()->ended && now - *runs_.front()->ended >= grace) {
    Stored& r = *runs_.front();
    settled_take_ = std::max(settled_take_, r.take);
    Summary m = summary(r);
    if (hand_over(r)) {
      kept_.push_back(m);
    } else {
      m.stored = false;
      m.bytes = 0;
      dropped_.push_back(m);
    }
    runs_.pop_front();
    bound(kept_);
    bound(dropped_);
  }
}

void Recorder::bound(std::deque<Summary>& d) {
  if (d.size() > kMaxHistory) d.pop_front();
}

std::vector<Recorder::Summary> Recorder::with_kept(std::vector<Summary> out) const {
  for (Summary m : kept_) {
    m.stored = store_->has(session_, m.run) != RunStore::Has::none;  // the budget may take it
    out.push_back(m);
  }
  std::sort(out.begin(), out.end(),
            [](const Summary& a, const Summary& b) { return a.run < b.run; });
  return out;
}

std::vector<Recorder::Summary> Recorder::list() const {
  std::lock_guard lock(mutex_);
  std::vector<Summary> out;
  for (const auto& r : runs_) out.push_back(summary(*r));
  return with_kept(std::move(out));
}

std::vector<Recorder::Summary> Recorder::history() const {
  std::lock_guard lock(mutex_);
  std::vector<Summary> out(dropped_.begin(), dropped_.end());
  for (const auto& r : runs_) out.push_back(summary(*r));
  out = with_kept(std::move(out));
  if (out.size() > kMaxHistory) out.erase(out.begin(), out.end() - kMaxHistory);
  return out;
}

void Recorder::drop_oldest() {
  Summary m = summary(*runs_.front());
  m.stored = false;
  m.bytes = 0;
  dropped_.push_back(m);
  if (dropped_.size() + runs_.size() > kMaxHistory) dropped_.pop_front();
  budget_->give(runs_.front()->bytes);
  runs_.pop_front();
}

dicom::Run Recorder::exported(const Stored& r) {
  dicom::Run d = r.run;  // the pixels are shared, not copied
  for (std::size_t k = 0; k < d.frames.size(); ++k)
    d.frames[k].time_ms =
        std::chrono::duration<double, std::milli>(r.captured[k] - r.captured[0]).count();
  d.date = utc(r.captured[0], "%Y%m%d", false);
  d.time = utc(r.captured[0], "%H%M%S", true);
  d.air_kerma_mgy = r.kerma1 - r.kerma0;
  d.dap_gy_cm2 = r.dap1 - r.dap0;
  if (r.subtraction == protocol::Subtraction::dsa) d.masks = masks_of(r.numbers, r.mask_numbers);
  return d;
}

bool Recorder::held(int number) const {
  std::lock_guard lock(mutex_);
  return std::any_of(runs_.begin(), runs_.end(),
                     [&](const auto& r) { return r->number == number && !r->run.frames.empty(); });
}

std::optional<dicom::Run> Recorder::run(int number) const {
  dicom::Run d;
  std::vector<std::uint32_t> slots;
  int fd = -1;
  std::string path;
  std::size_t frame_bytes = 0;
  {
    std::lock_guard lock(mutex_);
    const auto it = std::find_if(runs_.begin(), runs_.end(), [&](const auto& r) {
      return r->number == number && !r->run.frames.empty();
    });
    if (it == runs_.end()) return std::nullopt;
    const Stored& r = **it;
    d = exported(r);
    if (!r.spool) return d;
    // A descriptor of its own: the run may be dropped (its file removed) while it is read.
    slots = r.slots;
    fd = r.spool->open_for_reading();
    path = r.spool->path();
    frame_bytes = r.spool->frame_bytes();
  }
  const auto pixels = RunStore::read_frames(fd, path, slots, frame_bytes);
  for (std::size_t k = 0; k < pixels.size(); ++k) d.frames[k].pixels = pixels[k];
  return d;
}

}  // namespace fluoro::server
