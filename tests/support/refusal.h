// What a refusal carries, for tests of code that refuses by throwing: the exception `f` throws,
// or a test failure when it throws none (or another kind).
#pragma once

#include <gtest/gtest.h>

#include "fluoro/renderer/renderer.h"

namespace fluoro::test {

// The InvalidSetting (the renderer's and the simulation's refusal, naming its field) `f` throws.
template <class F>
InvalidSetting refusal(F&& f) {
  try {
    f();
  } catch (const InvalidSetting& e) {
    return e;
  }
  ADD_FAILURE() << "no InvalidSetting";
  return InvalidSetting("none", "none");
}

}  // namespace fluoro::test
