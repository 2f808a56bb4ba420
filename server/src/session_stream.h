// What a session's two kinds of stream connection share (ws_connection.cpp, mjpeg_connection.cpp):
// the slot of the newest frame not yet sent, and the one way in and out of the session's
// subscribers. No network here: LatestFrame is unit-tested on its own.
#pragma once

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <memory>
#include <utility>

#include "server.h"
#include "tcp_rate.h"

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
    bool behind = false;    // f replaced a frame still unsent: the link is slower than the stream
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
      r.behind = pending_ != nullptr;
      r.dropped = r.behind ? 1 : 0;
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
  // an IDR asked for when the h264 stream lost a frame, and the link's rate told the session
  // when it fell behind).
  void keep(std::shared_ptr<const EncodedFrame> f) {
    const bool video = f->video;
    const LatestFrame::Offered r = latest_.offer(std::move(f));
    for (int k = 0; k < r.dropped; ++k) session_->count_dropped();
    if (r.want_key) session_->want_keyframe();
    // A stale frame (two encoders finished out of order) says nothing of the link.
    if (r.behind) session_->congested(this, measured(path()), video);
  }
  // A frame's `bytes` written (into the kernel): when what waits in the connection's path takes
  // longer than kMaxQueuePeriods of the stream to drain, the link is slower than the stream
  // before any frame is lost, and the session hears so at once. Latest-wins alone reacts only
  // once two frames wait here, behind a full kernel queue: hundreds of ms late on a 1 Mbit/s
  // link. While the kernel's rate sample is app-limited (at a connection's start it is the
  // handshake's, gigabits), the queue is measured in frames instead: over two of them, and over
  // what the socket may hold unsent anyway.
  void sent(const EncodedFrame& f, std::size_t bytes) {
    if (!(f.fps > 0)) return;
    const net::Path p = path();
    const bool behind = p.app_limited
                            ? p.queued_bytes > std::max(std::size_t(net::kUnsentBytes), 2 * bytes)
                            : p.queued_s() > kMaxQueuePeriods / f.fps;
    if (behind) session_->congested(this, measured(p), f.video);
  }
  // The rate to cut to: an app-limited sample measures nothing (0: not known).
  static double measured(const net::Path& p) { return p.app_limited ? 0 : p.kbps; }
  static constexpr double kMaxQueuePeriods = 2;
  // The kernel's view of the connection's path (net/tcp_rate.h). A write's own duration says
  // much less: it waits for the frames before it, and read 125 kbit/s on a link that carried 910.
  virtual net::Path path() = 0;
  Server& server_;
  std::shared_ptr<Session> session_;
  Slot slot_;  // the TCP connection's place under the caps
  LatestFrame latest_;
  bool open_ = false;  // joined and not yet left
};

}  // namespace fluoro::server
