#include "stills.h"

namespace fluoro::server {

std::shared_ptr<const StillFrame> StillCache::find(const FrameKey& k) const {
  std::lock_guard lock(mutex_);
  return last_ && last_->key == k ? last_ : nullptr;
}

void StillCache::keep(std::shared_ptr<const StillFrame> f) {
  std::lock_guard lock(mutex_);
  last_ = std::move(f);
}

}  // namespace fluoro::server
