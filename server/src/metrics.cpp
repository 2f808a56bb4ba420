#include "metrics.h"

#include <cstdio>

#include "fluoro/protocol/messages.h"

namespace fluoro::server {
namespace {

std::string num(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.15g", v);
  return b;
}

void counter(std::string& out, const char* name, const char* help, std::uint64_t v) {
  out += std::string("# HELP ") + name + " " + help + "\n# TYPE " + name + " counter\n" + name +
         " " + std::to_string(v) + "\n";
}

void gauge(std::string& out, const char* name, const char* help, double v) {
  out += std::string("# HELP ") + name + " " + help + "\n# TYPE " + name + " gauge\n" + name + " " +
         num(v) + "\n";
}

}  // namespace

Histogram::Histogram(std::vector<double> bounds)
    : bounds_(std::move(bounds)), counts_(bounds_.size() + 1, 0) {}

void Histogram::observe(double v) {
  std::lock_guard lock(mutex_);
  std::size_t k = 0;
  while (k < bounds_.size() && v > bounds_[k]) ++k;
  ++counts_[k];
  sum_ += v;
  ++count_;
}

void Histogram::write(std::string& out, const std::string& name, const std::string& help) const {
  out += "# HELP " + name + " " + help + "\n# TYPE " + name + " histogram\n";
  write_series(out, name, "");
}

void Histogram::write_series(std::string& out, const std::string& name,
                             const std::string& labels) const {
  std::lock_guard lock(mutex_);
  const std::string more = labels.empty() ? "" : labels + ",";
  const std::string own = labels.empty() ? "" : "{" + labels + "}";
  std::uint64_t cum = 0;
  for (std::size_t k = 0; k < bounds_.size(); ++k) {
    cum += counts_[k];
    out +=
        name + "_bucket{" + more + "le=\"" + num(bounds_[k]) + "\"} " + std::to_string(cum) + "\n";
  }
  cum += counts_.back();
  out += name + "_bucket{" + more + "le=\"+Inf\"} " + std::to_string(cum) + "\n";
  out += name + "_sum" + own + " " + num(sum_) + "\n" + name + "_count" + own + " " +
         std::to_string(count_) + "\n";
}

void RouteHistograms::observe(const std::string& route, const std::string& method, double seconds) {
  std::lock_guard lock(mutex_);
  auto& h = series_[{route, method}];
  if (!h)
    h = std::make_unique<Histogram>(
        std::vector<double>{0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 10});
  h->observe(seconds);
}

void RouteHistograms::write(std::string& out, const std::string& name,
                            const std::string& help) const {
  out += "# HELP " + name + " " + help + "\n# TYPE " + name + " histogram\n";
  std::lock_guard lock(mutex_);
  for (const auto& [key, h] : series_)  // labels from the fixed sets: nothing to escape
    h->write_series(out, name, "route=\"" + key.first + "\",method=\"" + key.second + "\"");
}

const char* build_version() { return FLUORO_VERSION; }

std::string prometheus_text(const Metrics& m, const Gauges& g) {
  std::string out;
  out +=
      "# HELP fluoro_build_info The build: its version and the protocol version it speaks.\n"
      "# TYPE fluoro_build_info gauge\n"
      "fluoro_build_info{version=\"" FLUORO_VERSION "\",protocol_version=\"" +
      std::to_string(protocol::kVersion) + "\",build_type=\"" FLUORO_BUILD_TYPE "\"} 1\n";
  gauge(out, "fluoro_sessions", "Sessions open.", g.sessions);
  gauge(out, "fluoro_connections", "WebSocket and MJPEG connections streaming frames.",
        g.connections);
  gauge(out, "fluoro_volumes", "Volumes resident on the GPU.", g.volumes);
  gauge(out, "fluoro_gpu_bytes", "GPU bytes held by volumes.", double(g.gpu_bytes));
  gauge(out, "fluoro_gpu_budget_bytes", "The GPU memory budget (--gpu-budget-mb).",
        double(g.gpu_budget_bytes));
  gauge(out, "fluoro_render_queue_depth", "Render jobs waiting for the render thread.",
        double(g.queue_depth));
  counter(out, "fluoro_frames_rendered_total", "Frames rendered (reused static frames included).",
          m.frames_rendered);
  counter(out, "fluoro_frames_reused_total",
          "Frames whose pose and settings were unchanged (no GPU work).", m.frames_reused);
  counter(out, "fluoro_frames_reduced_total",
          "Frames rendered at a cheaper adaptive-quality level (the image was changing).",
          m.frames_reduced);
  counter(out, "fluoro_frames_banded_total",
          "Full-quality frames rendered in bands of rows between other sessions' frames.",
          m.frames_banded);
  counter(out, "fluoro_frames_sent_total", "Frames written to clients.", m.frames_sent);
  counter(out, "fluoro_frames_dropped_total",
          "Frames replaced unsent because a client read too slowly.", m.frames_dropped);
  counter(out, "fluoro_ticks_skipped_total", "Frame ticks skipped because rendering was behind.",
          m.ticks_skipped);
  counter(out, "fluoro_render_errors_total", "Renders that failed.", m.render_errors);
  counter(out, "fluoro_controls_total", "Control messages applied.", m.controls);
  counter(out, "fluoro_control_errors_total", "Control messages refused.", m.control_errors);
  counter(out, "fluoro_http_requests_total", "HTTP requests answered.", m.http_requests);
  counter(out, "fluoro_http_errors_total", "HTTP requests refused (4xx/5xx).", m.http_errors);
  counter(out, "fluoro_volumes_loaded_total", "Volumes loaded.", m.volumes_loaded);
  counter(out, "fluoro_volumes_evicted_total", "Unused volumes evicted to fit the GPU budget.",
          m.volumes_evicted);
  counter(out, "fluoro_sessions_created_total", "Sessions created.", m.sessions_created);
  counter(out, "fluoro_sessions_ended_total", "Sessions ended (deleted, idle or at shutdown).",
          m.sessions_ended);
  counter(out, "fluoro_record_write_errors_total",
          "Ended sessions' records the --state-dir database did not take (kept in memory).",
          g.record_write_errors);
  counter(out, "fluoro_pacs_sent_total", "Objects (runs, dose reports) the PACS stored (--pacs).",
          g.pacs_sent);
  counter(out, "fluoro_pacs_errors_total",
          "Sends to the PACS that failed and will be tried again (down, slow, garbage).",
          g.pacs_failures);
  counter(out, "fluoro_pacs_dropped_total",
          "Objects dropped unsent: refused for good by the PACS, or past --pacs-queue-mib.",
          g.pacs_dropped);
  gauge(out, "fluoro_pacs_queue_bytes", "Bytes waiting on disk for the PACS.",
        double(g.pacs_queue_bytes));
  counter(out, "fluoro_run_write_errors_total",
          "Recorded runs' frames or files the --state-dir disk did not take (a full disk).",
          g.run_write_errors);
  m.render_seconds.write(out, "fluoro_render_seconds",
                         "Render time per frame (GPU work and read-back).");
  m.encode_seconds.write(out, "fluoro_encode_seconds",
                         "Encode time per frame (display mapping and compression).");
  m.http_seconds.write(out, "fluoro_http_request_duration_seconds",
                       "HTTP requests by route and method: the header read to the answer handed to "
                       "the socket (to the upgrade's start for a stream).");
  return out;
}

}  // namespace fluoro::server
