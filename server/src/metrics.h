// The daemon's counters and histograms, written as Prometheus text for GET /metrics.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

namespace fluoro::server {

// A Prometheus histogram with fixed bucket bounds (seconds).
class Histogram {
 public:
  explicit Histogram(std::vector<double> bounds);
  void observe(double v);
  void write(std::string& out, const std::string& name, const std::string& help) const;
  // The buckets, sum and count alone, with labels ('route="/v1",method="GET"') on each.
  void write_series(std::string& out, const std::string& name, const std::string& labels) const;

 private:
  std::vector<double> bounds_;
  mutable std::mutex mutex_;           // the render thread and encoders observe, /metrics reads
  std::vector<std::uint64_t> counts_;  // one per bound, then +Inf
  double sum_ = 0;
  std::uint64_t count_ = 0;
};

// One histogram per route and method (routing.h's route_template and method_label: a bounded
// set), made when first observed.
class RouteHistograms {
 public:
  void observe(const std::string& route, const std::string& method, double seconds);
  void write(std::string& out, const std::string& name, const std::string& help) const;

 private:
  mutable std::mutex mutex_;
  std::map<std::pair<std::string, std::string>, std::unique_ptr<Histogram>> series_;
};

struct Metrics {
  std::atomic<std::uint64_t> frames_rendered{0}, frames_sent{0}, frames_dropped{0},
      ticks_skipped{0};
  std::atomic<std::uint64_t> frames_reused{0}, frames_reduced{0}, frames_banded{0},
      render_errors{0}, controls{0}, control_errors{0};
  std::atomic<std::uint64_t> http_requests{0}, http_errors{0}, volumes_loaded{0},
      volumes_evicted{0};
  std::atomic<std::uint64_t> sessions_created{0}, sessions_ended{0};
  Histogram render_seconds{{0.001, 0.002, 0.005, 0.01, 0.02, 0.033, 0.05, 0.1, 0.2, 0.5, 1, 2}};
  Histogram encode_seconds{{0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1}};
  // From the request's header to its answer handed to the socket (the upgrade's start, for a
  // stream).
  RouteHistograms http_seconds;
};

// Gauges sampled when /metrics is read.
struct Gauges {
  int sessions = 0, connections = 0, volumes = 0;
  std::size_t gpu_bytes = 0, gpu_budget_bytes = 0, queue_depth = 0;
  std::uint64_t record_write_errors = 0;  // RecordStore's (a counter it keeps)
  std::uint64_t run_write_errors = 0;     // RunStore's
  std::uint64_t pacs_sent = 0, pacs_failures = 0, pacs_dropped = 0;  // PacsSender's
  std::int64_t pacs_queue_bytes = 0;
};

std::string prometheus_text(const Metrics& m, const Gauges& g);
const char* build_version();  // the project's version (CMake's), as fluoro_build_info gives it

}  // namespace fluoro::server
