#include "viewers.h"

#include <algorithm>

namespace fluoro::server {

Viewers::Viewers(int max_connections) : max_(max_connections) {}

std::vector<std::shared_ptr<Subscriber>> Viewers::live() const {
  std::vector<std::shared_ptr<Subscriber>> out;
  std::erase_if(subs_, [](const std::weak_ptr<Subscriber>& w) { return w.expired(); });
  for (const auto& w : subs_)
    if (auto s = w.lock()) out.push_back(std::move(s));
  return out;
}

Viewers::Join Viewers::join(const std::shared_ptr<Subscriber>& s) {
  std::lock_guard lock(mutex_);
  if (closed_) return Join::ended;
  if (int(live().size()) >= max_) return Join::full;
  subs_.push_back(s);
  return Join::ok;
}

void Viewers::leave(const Subscriber* s) {
  std::lock_guard lock(mutex_);
  std::erase_if(subs_, [&](const auto& w) {
    auto p = w.lock();
    return !p || p.get() == s;
  });
  if (subs_.empty()) idle_since_ = Clock::now();
}

bool Viewers::closed() const {
  std::lock_guard lock(mutex_);
  return closed_;
}

bool Viewers::close(const std::string& reason) {
  std::vector<std::shared_ptr<Subscriber>> subs;
  {
    std::lock_guard lock(mutex_);
    if (closed_) return false;
    closed_ = true;
    subs = live();
    subs_.clear();
  }
  for (auto& s : subs) s->end(reason);
  return true;
}

void Viewers::tell(const std::string& event) {
  std::vector<std::shared_ptr<Subscriber>> subs;
  {
    std::lock_guard lock(mutex_);
    subs = live();
  }
  for (auto& s : subs) s->event(event);
}

bool Viewers::deliver(const std::shared_ptr<const EncodedFrame>& f) {
  std::vector<std::shared_ptr<Subscriber>> subs;
  {
    std::lock_guard lock(mutex_);
    if (closed_ || f->number <= last_delivered_) return false;
    last_delivered_ = f->number;
    subs = live();
  }
  for (auto& s : subs) s->frame(f);
  return true;
}

Viewers::Wants Viewers::wants() const {
  std::lock_guard lock(mutex_);
  Wants w;
  for (const auto& s : live()) {
    w.message = w.message || s->wants_message();
    w.jpeg = w.jpeg || s->wants_jpeg();
  }
  return w;
}

int Viewers::count() const {
  std::lock_guard lock(mutex_);
  return int(live().size());
}

double Viewers::idle_s(Clock::time_point now) const {
  std::lock_guard lock(mutex_);
  if (!live().empty()) return 0;
  return std::chrono::duration<double>(now - idle_since_).count();
}

}  // namespace fluoro::server
