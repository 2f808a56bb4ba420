// The render thread: the only thread that touches OpenGL. It creates the Renderer (and its
// EGL context), then runs jobs: frame jobs in the order they were submitted (each session
// keeps at most one waiting, so the queue is a fair round-robin), and background steps (a
// volume upload, a slab at a time) between frames, so an upload never stalls the frames of
// other sessions by more than one step.
#pragma once

#include <condition_variable>
#include <deque>
#include <functional>
#include <future>
#include <mutex>
#include <string>
#include <thread>

#include "fluoro/renderer/renderer.h"

namespace fluoro::server {

class RenderService {
 public:
  RenderService();   // throws std::runtime_error when no EGL display works
  ~RenderService();  // finishes the job running, drops the rest, frees the GPU

  void submit_frame(std::function<void(Renderer&)> job);
  // step() is called on the render thread until it returns true. It handles its own errors
  // (one that escapes is logged and the job dropped).
  void submit_background(std::function<bool(Renderer&)> step);

  // Runs f on the render thread and waits for its result (set-up and deletes, not frames).
  template <class F>
  auto call(F f) -> decltype(f(std::declval<Renderer&>())) {
    using R = decltype(f(std::declval<Renderer&>()));
    auto task = std::make_shared<std::packaged_task<R(Renderer&)>>(std::move(f));
    auto fut = task->get_future();
    submit_frame([task](Renderer& r) { (*task)(r); });
    return fut.get();
  }

  std::size_t queue_depth() const;
  const std::string& gl_renderer() const { return gl_renderer_; }
  const std::string& egl_platform() const { return egl_platform_; }

 private:
  using Background = std::function<bool(Renderer&)>;
  void run(std::promise<void>& ready);

  // The queues: any thread submits, the render thread (thread_) takes; everything GL is the
  // render thread's alone.
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<std::function<void(Renderer&)>> frames_;
  std::deque<Background> background_;
  bool stop_ = false;
  std::string gl_renderer_, egl_platform_;
  std::thread thread_;
};

}  // namespace fluoro::server
