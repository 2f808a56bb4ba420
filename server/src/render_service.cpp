#include "render_service.h"

#include <optional>

#include "log.h"

namespace fluoro::server {

RenderService::RenderService() {
  std::promise<void> ready;
  auto started = ready.get_future();
  thread_ = std::thread([this, &ready] { run(ready); });
  try {
    started.get();
  } catch (...) {
    thread_.join();
    throw;
  }
}

RenderService::~RenderService() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  cv_.notify_all();
  thread_.join();
}

void RenderService::submit_frame(std::function<void(Renderer&)> job) {
  {
    std::lock_guard lock(mutex_);
    frames_.push_back(std::move(job));
  }
  cv_.notify_one();
}

void RenderService::submit_background(std::function<bool(Renderer&)> step) {
  {
    std::lock_guard lock(mutex_);
    background_.push_back(std::move(step));
  }
  cv_.notify_one();
}

std::size_t RenderService::queue_depth() const {
  std::lock_guard lock(mutex_);
  return frames_.size();
}

void RenderService::run(std::promise<void>& ready) {
  std::unique_ptr<Renderer> renderer;
  try {
    renderer = std::make_unique<Renderer>();
    gl_renderer_ = renderer->gl_renderer();
    egl_platform_ = renderer->egl_platform();
  } catch (...) {
    ready.set_exception(std::current_exception());
    return;
  }
  ready.set_value();
  for (;;) {
    std::function<void(Renderer&)> frame;
    std::optional<Background> bg;
    {
      std::unique_lock lock(mutex_);
      cv_.wait(lock, [&] { return stop_ || !frames_.empty() || !background_.empty(); });
      if (stop_) break;
      if (!frames_.empty()) {
        frame = std::move(frames_.front());
        frames_.pop_front();
      } else {
        bg = std::move(background_.front());
        background_.pop_front();
      }
    }
    if (frame) {
      try {
        frame(*renderer);
      } catch (const std::exception& e) {  // jobs report their own errors; this is a last guard
        FLUORO_LOG(error, "render job failed: " << e.what());
      } catch (...) {
        FLUORO_LOG(error, "render job failed: unknown exception");
      }
      // One background step after each frame, so uploads progress under load too.
      std::lock_guard lock(mutex_);
      if (!background_.empty() && frames_.empty()) continue;  // the idle branch takes it
      if (!background_.empty()) {
        bg = std::move(background_.front());
        background_.pop_front();
      }
    }
    if (bg) {
      bool done = true;
      try {
        done = (*bg)(*renderer);
      } catch (const std::exception& e) {
        FLUORO_LOG(error, "background job failed: " << e.what());
      } catch (...) {
        FLUORO_LOG(error, "background job failed: unknown exception");
      }
      if (!done) {
        std::lock_guard lock(mutex_);
        background_.push_front(std::move(*bg));
      }
    }
  }
  renderer.reset();  // frees every texture and the context on this thread
}

}  // namespace fluoro::server
