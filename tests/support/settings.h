// One patch per setting, made from the settings lists themselves (protocol/settings.h): each
// sets one field of a spec to a valid value other than the base state's, so a test that walks
// them covers every setting, and a new setting added to a list is covered without a line here.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <type_traits>
#include <vector>

#include "fluoro/protocol/settings.h"
#include "fluoro/sim/state.h"

namespace fluoro::test {

struct FieldPatch {
  std::string path;             // "effects.noise_seed", "format" (top-level), "motion.cardiac.on"
  std::string group;            // "pose", "detector", "beam", "effects", "respiration", "cardiac",
                                // "display", "session"
  protocol::SessionSpec patch;  // that field alone
};

namespace detail {

template <class T>
double current(const T& v) {
  if constexpr (std::is_arithmetic_v<T>) return double(v);
  return std::nan("");
}
template <class T>
double current(const std::optional<T>& v) {
  if constexpr (std::is_arithmetic_v<T>) return v ? double(*v) : std::nan("");
  return std::nan("");
}

// A valid value of the rule's kind, other than the state's current one.
template <class S>
double other(const protocol::rule::Number& r, const S& now, const std::string& name) {
  if (name == "sod_mm") return 700;  // below the default SID of 1100, as the pair must be
  const double a = r.lo + 0.3 * (r.hi - r.lo), b = r.lo + 0.6 * (r.hi - r.lo);
  return a == current(now) ? b : a;
}
template <class S>
int other(const protocol::rule::Integer& r, const S& now, const std::string&) {
  const int a = r.lo + (r.hi - r.lo) * 3 / 10, b = r.lo + (r.hi - r.lo) * 6 / 10;
  return a == current(now) ? b : a;
}
template <class S>
bool other(protocol::rule::Flag, const S& now, const std::string&) {
  return !bool(now);
}
template <std::size_t N, class S>
std::array<double, N> other(const protocol::rule::Numbers<N>& r, const S&, const std::string&) {
  std::array<double, N> v{};
  for (std::size_t k = 0; k < N; ++k) v[k] = r.lo + (0.1 + 0.05 * double(k)) * (r.hi - r.lo);
  return v;
}
template <class S>
std::uint64_t other(protocol::rule::Seed, const S&, const std::string&) {
  return 1234567;
}
template <class S>
std::string other(protocol::rule::Name, const S&, const std::string&) {
  return "slices";  // the one Name is the method (the state's default: raymarch)
}
template <class E, std::size_t N, class S>
E other(const protocol::rule::Choice<E, N>& c, const S& now, const std::string&) {
  for (const auto& [e, name] : c.names)
    if (!(e == now)) return e;
  return c.names[0].first;
}

template <class List, class StateGroup, class SpecGroup>
void add(std::vector<FieldPatch>& out, const std::string& prefix, const std::string& group,
         List list, const StateGroup& state, SpecGroup spec_group) {
  int n = 0;
  list([&](const char*, const auto&, const auto&) { ++n; }, state);
  for (int k = 0; k < n; ++k) {
    FieldPatch p;
    p.group = group;
    int i = 0;
    list(
        [&](const char* name, const auto& rule, const auto& now, auto& field) {
          if (i++ != k) return;
          p.path = prefix + name;
          field = other(rule, now, name);
        },
        state, spec_group(p.patch));
    out.push_back(std::move(p));
  }
}

}  // namespace detail

// Every setting of every list, against `base`.
inline std::vector<FieldPatch> one_field_patches(const sim::SessionState& base) {
  using namespace protocol;
  using detail::add;
  std::vector<FieldPatch> out;
  add(
      out, "pose.", "pose", pose_fields, base.pose,
      [](SessionSpec & s) -> auto& { return s.pose; });
  add(
      out, "detector.", "detector", detector_fields, base.detector,
      [](SessionSpec & s) -> auto& { return s.detector; });
  add(
      out, "", "session", session_fields, base, [](SessionSpec & s) -> auto& { return s; });
  add(
      out, "", "display", display_fields, base.display, [](SessionSpec & s) -> auto& { return s; });
  add(
      out, "beam.", "beam", beam_fields, base.tube,
      [](SessionSpec & s) -> auto& { return s.beam; });
  add(
      out, "effects.", "effects", effects_fields, base.effects,
      [](SessionSpec & s) -> auto& { return s.effects; });
  add(
      out, "motion.respiration.", "respiration", respiration_fields, base.breathing,
      [](SessionSpec & s) -> auto& { return s.motion.respiration; });
  add(
      out, "motion.cardiac.", "cardiac", cardiac_fields, base.heart,
      [](SessionSpec & s) -> auto& { return s.motion.cardiac; });
  return out;
}

}  // namespace fluoro::test
