// A small C++ client for fluorod (docs/PROTOCOL.md): one-shot HTTP requests, and a session
// client that creates a session, keeps its WebSocket open, sends control messages and hands
// decoded frames and events to callbacks. Boost.Beast stays inside client*.cpp.
//
// Threading: each SessionClient runs its socket on a thread of its own; the handlers are
// called on that thread, one at a time. send() may be called from any thread.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "fluoro/protocol/messages.h"

namespace fluoro::protocol {

// A refused request: the HTTP status and the error body's code, field and message.
class ClientError : public std::runtime_error {
 public:
  ClientError(int status, std::string code, std::string field, const std::string& message);
  int status() const { return status_; }
  const std::string& code() const { return code_; }
  const std::string& field() const { return field_; }

 private:
  int status_;
  std::string code_, field_;
};

struct HttpReply {
  int status = 0;
  std::string content_type;
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;
  std::string header(const std::string& name) const;  // case-insensitive; "" when absent
};

// One blocking HTTP/1.1 request on a fresh connection. base_url is "http://host:port" (a
// trailing path is ignored); target starts with '/'. token, when not empty, goes as
// "Authorization: Bearer" (fluorod --auth-token-file). Throws std::runtime_error when the
// server cannot be reached or does not answer within timeout_s; any status is returned.
HttpReply http_request(const std::string& base_url, const std::string& method,
                       const std::string& target, const std::string& body = "",
                       const std::string& content_type = "application/json",
                       double timeout_s = 30.0, const std::string& token = "");

// The token a client program uses when none is given: $FLUORO_TOKEN, or "".
std::string token_from_env();

struct ReceivedFrame {
  FrameHeader header;
  std::vector<std::uint8_t> payload;
  double received_s = 0;  // client steady clock, seconds
  // Pose-to-frame latency: set on the first frame that reflects a control message this client
  // sent (header.last_seq), from that message's send time to this frame's arrival.
  std::optional<double> latency_ms;
};

class SessionClient {
 public:
  struct Handlers {
    std::function<void(const ReceivedFrame&)> on_frame;
    std::function<void(const Event&)> on_event;
    std::function<void(const std::string& reason)> on_close;  // the socket ended
  };

  struct Options {
    // When the socket ends without close() (the node died, the session was ended), create the
    // session again through base_url with the settings and pose last sent, reopen the socket
    // and report an event of type "recreated" (message: which session was lost and why, and its
    // new id). Retried every 200 ms for give_up_s, then on_close.
    bool recreate = false;
    double give_up_s = 15;
    std::string token;  // bearer token for every request and the WebSocket ("" : none)
  };

  // Creates a session (POST /v1/sessions) and opens its WebSocket. Throws ClientError when the
  // server refuses the session, std::runtime_error when it cannot be reached.
  SessionClient(std::string base_url, const SessionSpec& spec, Handlers handlers, Options options);
  SessionClient(std::string base_url, const SessionSpec& spec, Handlers handlers)
      : SessionClient(std::move(base_url), spec, std::move(handlers), Options{}) {}
  // Opens the WebSocket of an existing session.
  SessionClient(std::string base_url, std::string session_id, Handlers handlers,
                std::string token = "");
  ~SessionClient();  // closes the socket; the session itself stays until deleted or reaped
  SessionClient(const SessionClient&) = delete;
  SessionClient& operator=(const SessionClient&) = delete;

  std::string session_id() const;    // changes when the session is recreated
  std::string session_json() const;  // the server's reply on creation ("" when attached)

  std::uint64_t send(const Body& body);  // assigns the next sequence number and returns it
  // A device's new points as one binary FLDP message (docs/PROTOCOL.md): the cheap form of
  // device_points for a trainer's 250 Hz updates. Points go as float32.
  std::uint64_t send_points(const DevicePoints& p);
  void send_text(std::string raw);    // a raw text message, unvalidated (for tests)
  void send_binary(std::string raw);  // a raw binary message, unvalidated (for tests)
  bool connected() const;
  void close();   // WebSocket close handshake, then the thread ends
  void remove();  // DELETE /v1/sessions/{id}

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Steady-clock seconds, the clock ReceivedFrame::received_s uses.
double steady_seconds();

}  // namespace fluoro::protocol
