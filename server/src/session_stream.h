// What a session's two kinds of stream connection share (ws_connection.cpp, mjpeg_connection.cpp):
// the slot of the newest frame not yet sent, and the one way in and out of the session's
// subscribers. No network here: LatestFrame is unit-tested on its own.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <utility>

#include "server.h"

namespace fluoro::server {

// The newest frame a stream has not sent yet. A newer frame replaces a stale unsent one, so that
// at most two are unsent: the one being written and this. A frame older than one offered before
// is dropped: two encoder threads may hand over frames k + 1 and k in that order
// (Viewers::deliver calls out unlocked), and k must never follow k + 1.
// An h264 frame needs every frame since the last IDR: once one is lost (replaced unsent, or
// stale), the stream takes nothing but an IDR, and says so (want_key), so that a decoder is
// never left without its reference. One strand only.
class LatestFrame {
 public:
  struct Offered {
    int dropped = 0;        // frames dropped: the one f replaced, or f itself (the session counts)
    bool want_key = false;  // h264: the stream lost a frame and waits for an IDR
  };
  // Keeps f as the next frame to send, or drops it.
  Offered offer(std::shared_ptr<const EncodedFrame> f) {
    Offered r;
    const bool video = f->video, key = f->key;
    if (video && !key && !decodable_) {  // waits for an IDR, asked for already
      r.dropped = 1;
      return r;
    }
    bool kept = false;
    if (f->number <= newest_) {
      r.dropped = 1;
    } else {
      newest_ = f->number;
      r.dropped = pending_ != nullptr ? 1 : 0;
      pending_ = std::move(f);
      kept = true;
      if (video && key) decodable_ = true;
    }
    if (r.dropped && video && !(kept && key)) {  // an IDR that replaces a frame loses nothing
      if (pending_) ++r.dropped;                 // f, or a newer frame that needs the stale f
      pending_.reset();
      decodable_ = false;
      r.want_key = true;
    }
    return r;
  }
  // The frame to send next, leaving the slot empty; null when there is none.
  std::shared_ptr<const EncodedFrame> take() { return std::exchange(pending_, nullptr); }
  void clear() { pending_.reset(); }

 private:
  std::shared_ptr<const EncodedFrame> pending_;
  std::uint64_t newest_ = 0;  // the newest frame number offered
  bool decodable_ = false;    // h264: every frame since the last IDR sent or waiting to be
};

// A stream connection's place among its session's subscribers, counted in the connections
// gauge from join() to leave(), and its newest unsent frame. The connection's strand only.
class SessionStream : public Subscriber {
 protected:
  SessionStream(Server& server, std::shared_ptr<Session> session, Slot slot)
      : server_(server), session_(std::move(session)), slot_(std::move(slot)) {}

  // Once the stream is open (the upgrade accepted, the answer's head written).
  Session::Join join(const std::shared_ptr<Subscriber>& self) {
    open_ = true;
    server_.count_connection(+1);
    return session_->subscribe(self);
  }
  // The one teardown, whichever comes first: a failed read or write, or the session's end.
  // Once: later calls find the stream gone.
  void leave() {
    if (!open_) return;
    open_ = false;
    session_->unsubscribe(this);
    server_.count_connection(-1);
    latest_.clear();
  }
  // A frame handed over by an encoder, on the strand: the next to send, or a drop counted (and
  // an IDR asked for when the h264 stream lost a frame).
  void keep(std::shared_ptr<const EncodedFrame> f) {
    const bool video = f->video;
    const LatestFrame::Offered r = latest_.offer(std::move(f));
    for (int k = 0; k < r.dropped; ++k) session_->count_dropped();
    if (r.want_key) session_->want_keyframe();
    if (r.dropped) session_->congested(this, write_kbps_, video);
  }
  // A frame's message written: what the link carried while the write waited on it (a write
  // that completes at once says nothing of the link). An average of the last few.
  void wrote(std::size_t bytes, std::chrono::steady_clock::duration took) {
    const double s = std::chrono::duration<double>(took).count();
    if (s < 0.004) return;
    const double kbps = double(bytes) * 8 / s / 1000;
    write_kbps_ = write_kbps_ > 0 ? 0.7 * write_kbps_ + 0.3 * kbps : kbps;
  }

  Server& server_;
  std::shared_ptr<Session> session_;
  Slot slot_;  // the TCP connection's place under the caps
  LatestFrame latest_;
  bool open_ = false;      // joined and not yet left
  double write_kbps_ = 0;  // what the link carried while writes waited (0: not yet measured)
};

}  // namespace fluoro::server
