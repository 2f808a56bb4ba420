// fluorod: the Fluoro render server (docs/PROTOCOL.md). Starts with the built-in phantom loaded,
// serves HTTP and WebSocket on one port, and shuts down cleanly on SIGINT or SIGTERM: sessions
// are told, sockets closed, the GPU freed.
#include <chrono>
#include <csignal>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <thread>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/steady_timer.hpp>

#include "config.h"
#include "log.h"
#include "server.h"

using namespace fluoro::server;
namespace asio = boost::asio;

int main(int argc, char** argv) {
  // The HTTP client's wire log (FLUORO_WIRE_LOG, tests/conformance) records clients of fluorod's
  // API; fluorod's own posts to a PACS (--pacs) are another API and stay out of it.
  ::unsetenv("FLUORO_WIRE_LOG");
  Config config;
  try {
    config = parse_config(argc, argv);
    set_log_level(log_level_from_string(config.log_level));
    set_log_format(log_format_from_string(config.log_format));
  } catch (const HelpRequested&) {
    std::cout << usage();
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "fluorod: " << e.what() << "\n" << usage();
    return 2;
  }
  try {
    asio::io_context ioc(config.io_threads);
    auto server = std::make_unique<Server>(config, ioc);
    const Listening l = listen(*server, ioc, config.bind, static_cast<unsigned short>(config.port));
    FLUORO_EVENT(info, "listening", {},
                 "listening on http://" << config.bind << ":" << l.port << " (data root "
                                        << (config.data_root.empty() ? "none" : config.data_root)
                                        << ")");
    if (!config.port_file.empty()) {
      std::ofstream(config.port_file + ".tmp") << l.port << "\n";
      std::rename((config.port_file + ".tmp").c_str(),
                  config.port_file.c_str());  // readers see it whole
    }
    // Shutdown: stop accepting, end every session (each connection gets a "closing" event and
    // a close frame), give the sockets a moment to flush, then stop the io threads.
    asio::signal_set signals(ioc, SIGINT, SIGTERM);
    asio::steady_timer grace(ioc);
    signals.async_wait([&](boost::system::error_code ec, int sig) {
      if (ec) return;
      FLUORO_LOG(info, "signal " << sig << ": shutting down");
      l.stop();
      server->shutdown("server shutting down");
      grace.expires_after(std::chrono::milliseconds(300));
      grace.async_wait([&](boost::system::error_code) { ioc.stop(); });
    });
    // An exception out of a handler would end an io thread (and the process): the last guard
    // logs it and the thread runs on (Asio's documented pattern).
    auto serve = [&] {
      for (;;) {
        try {
          ioc.run();
          return;
        } catch (const std::exception& e) {
          FLUORO_LOG(error, "io thread: " << e.what() << " (serving on)");
        } catch (...) {
          FLUORO_LOG(error, "io thread: unknown exception (serving on)");
        }
      }
    };
    std::vector<std::thread> threads;
    for (int i = 1; i < config.io_threads; ++i) threads.emplace_back(serve);
    serve();
    for (auto& t : threads) t.join();
    server.reset();  // the render thread frees the GPU
    FLUORO_LOG(info, "stopped");
  } catch (const std::exception& e) {
    std::cerr << "fluorod: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
