// fluorod's state and its REST API, apart from the network (http.cpp speaks Beast and hands
// requests here): the render service, the volume registry, the sessions and the metrics.
#pragma once

#include <chrono>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/thread_pool.hpp>

#include "config.h"
#include "errors.h"
#include "metrics.h"
#include "render_service.h"
#include "session.h"
#include "volumes.h"

namespace fluoro::server {

struct Request {
  std::string method, path, query;   // path without the query string
  std::string content_type;
  std::string body;
};

struct Response {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;
};
using Reply = std::function<void(Response)>;   // may be called on any thread, exactly once

Response error_response(const ApiError& e);

class Server {
 public:
  Server(Config config, boost::asio::io_context& ioc);   // starts the render thread, loads the phantom
  ~Server();

  // Answers one REST request (everything but the WebSocket and MJPEG streams).
  void handle(const Request& req, Reply reply);

  std::shared_ptr<Session> session(const std::string& id) const;   // null when there is none
  // Stops the session; its volume is released on the render thread, then done() is called.
  void end_session(const std::string& id, const std::string& reason, std::function<void()> done = {});
  void shutdown(const std::string& reason);   // ends every session

  const Config& config() const { return config_; }
  Metrics& metrics() { return metrics_; }
  void count_connection(int delta) { connections_ += delta; }

 private:
  void create_session(const Request& req, Reply& reply);
  void render_once(const Request& req, Reply reply);
  VolumeEntry grow_vessels(const std::string& id, const std::string& body);   // POST .../vessels
  void load_volume(const Request& req, Reply reply);
  void upload_volume(const Request& req, Reply reply);
  std::string health() const;

  Config config_;
  boost::asio::io_context& ioc_;
  Metrics metrics_;
  std::unique_ptr<RenderService> render_;
  std::shared_ptr<VolumeRegistry> volumes_;
  boost::asio::thread_pool encoders_;
  const std::chrono::steady_clock::time_point started_;

  mutable std::mutex mutex_;
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  std::uint64_t next_session_ = 1;
  std::atomic<int> connections_{0};
  QualityMemory quality_memory_;   // render thread only (session.h)
};

// Serves HTTP and WebSocket on bind:port (port 0: an ephemeral one) on the io_context's
// threads. Throws std::runtime_error when the address cannot be bound.
struct Listening {
  unsigned short port = 0;
  std::function<void()> stop;   // closes the listening socket (open connections stay)
};
Listening listen(Server& server, boost::asio::io_context& ioc, const std::string& bind, unsigned short port);

}  // namespace fluoro::server
