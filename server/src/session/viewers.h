// A session's subscribers (WebSocket and MJPEG connections): who is watching, what they want,
// and the fan-out of frames and events to them. Like Beast chat-multi's shared_state: its own
// mutex guards only the list; a copy is taken under it and the subscribers are called with no
// lock held, so a subscriber may call back into the session.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

namespace fluoro::server {

// One frame, encoded once and shared by every subscriber.
struct EncodedFrame {
  std::uint64_t number = 0;
  std::vector<std::uint8_t> message;  // WebSocket binary message: header + payload (session format)
  std::vector<std::uint8_t> jpeg;     // for MJPEG subscribers (empty when none)
  // message is an h264 access unit: a viewer can show it only after every frame since the last
  // key frame (SessionStream).
  bool video = false, key = false;
  double fps = 0;  // the stream's rate when it was made: how fast its successors come
  // The frame's own events a WebSocket sends just before message, in order: "motion" (breathing
  // or a heartbeat on), "tips" (devices). Empty: none.
  std::vector<std::string> events;
};

class Subscriber {
 public:
  virtual ~Subscriber() = default;
  // Called from any thread; must not block (post to the connection's strand).
  virtual void frame(std::shared_ptr<const EncodedFrame> f) = 0;
  virtual void event(std::string json) = 0;
  virtual void end(std::string reason) = 0;            // the session is over: close after telling
  virtual bool wants_message() const { return true; }  // the session-format message
  virtual bool wants_jpeg() const { return false; }    // MJPEG parts
};

class Viewers {
 public:
  using Clock = std::chrono::steady_clock;
  explicit Viewers(int max_connections);

  enum class Join { ok, ended, full };
  Join join(const std::shared_ptr<Subscriber>& s);
  void leave(const Subscriber* s);
  // Ends every subscriber with `reason`; later joins are refused. False when closed already.
  bool close(const std::string& reason);
  bool closed() const;  // close() has been called: no frame will go out any more

  void tell(const std::string& event);  // to every subscriber
  // A finished frame to every subscriber; dropped when a later one went out already (two
  // encoders may finish out of order) or after close. True when it went out.
  bool deliver(const std::shared_ptr<const EncodedFrame>& f);

  struct Wants {
    bool message = false, jpeg = false;
    bool any() const { return message || jpeg; }
  };
  Wants wants() const;  // what the frames must carry; nothing when no one watches
  int count() const;
  // How long no one has watched (0 while someone does).
  double idle_s(Clock::time_point now) const;

 private:
  std::vector<std::shared_ptr<Subscriber>> live() const;  // under mutex_

  const int max_;
  mutable std::mutex mutex_;
  mutable std::vector<std::weak_ptr<Subscriber>> subs_;  // expired ones pruned as they are met
  bool closed_ = false;
  std::uint64_t last_delivered_ = 0;
  Clock::time_point idle_since_ = Clock::now();
};

}  // namespace fluoro::server
