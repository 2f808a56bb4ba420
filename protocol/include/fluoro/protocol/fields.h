// Readers for JSON fields and for numbers given as flags or config values. Every parser that
// refuses a client's or an operator's input does it the same way: a ProtocolError naming the
// field and the reason (docs/PROTOCOL.md, "Errors"), so the texts cannot drift between them.
// Header-only: the sanitized daemons and test_protocol_asan compile the message files on their
// own (FLUORO_PROTOCOL_MESSAGES).
#pragma once

#include <array>
#include <cmath>
#include <cstddef>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "fluoro/protocol/messages.h"

namespace fluoro::protocol {

// `text` as a JSON object; `what` names it when it is another JSON value ("a session" gives
// "a session must be a JSON object").
inline nlohmann::json parse_json_object(const std::string& text, const std::string& what) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {  // syntax errors, and numbers beyond double
    throw ProtocolError("", std::string("malformed JSON: ") + e.what());
  }
  if (!j.is_object()) throw ProtocolError("", what + " must be a JSON object");
  return j;
}

// The first field of `j` not in `allowed` is refused: a misspelt field would otherwise be
// ignored silently.
template <class Names>
void only_fields_of(const nlohmann::json& j, const Names& allowed) {
  for (auto it = j.begin(); it != j.end(); ++it) {
    bool ok = false;
    for (std::string_view a : allowed) ok = ok || it.key() == a;
    if (!ok) throw ProtocolError(it.key(), "unknown field");
  }
}
inline void only_fields(const nlohmann::json& j, std::initializer_list<std::string_view> allowed) {
  only_fields_of(j, allowed);
}

template <class T>
T required(std::optional<T> v, const std::string& key) {
  if (!v) throw ProtocolError(key, "missing");
  return *std::move(v);
}

// j[key] within [lo, hi] ((lo, hi] when lo_open); nullopt when absent.
inline std::optional<double> read_number(const nlohmann::json& j, const char* key, double lo,
                                         double hi, bool lo_open = false) {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_number()) throw ProtocolError(key, "must be a number");
  const double v = it->get<double>();
  if (!std::isfinite(v)) throw ProtocolError(key, "must be finite");
  if ((lo_open ? v <= lo : v < lo) || v > hi)
    throw ProtocolError(key, "out of range (" + std::string(lo_open ? "(" : "[") +
                                 std::to_string(lo) + ", " + std::to_string(hi) + "])");
  return v;
}

inline std::optional<int> read_integer(const nlohmann::json& j, const char* key, int lo, int hi) {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_number_integer()) throw ProtocolError(key, "must be a whole number");
  const auto v = it->get<long long>();
  if (v < lo || v > hi)
    throw ProtocolError(key,
                        "out of range [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return int(v);
}

inline std::optional<bool> read_bool(const nlohmann::json& j, const char* key) {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_boolean()) throw ProtocolError(key, "must be true or false");
  return it->get<bool>();
}

inline std::optional<std::string> read_string(const nlohmann::json& j, const char* key) {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_string()) throw ProtocolError(key, "must be a string");
  return it->get<std::string>();
}

// One number of an array (or a value read on its own): finite and within [lo, hi], else
// refused with `reason` (default: "must be a finite number within [lo, hi]").
inline double read_finite(const nlohmann::json& v, const std::string& field, double lo, double hi,
                          const std::string& reason = "") {
  if (!v.is_number() || !std::isfinite(v.get<double>()) || v.get<double>() < lo ||
      v.get<double>() > hi)
    throw ProtocolError(field, !reason.empty()
                                   ? reason
                                   : "must be a finite number within [" + std::to_string(lo) +
                                         ", " + std::to_string(hi) + "]");
  return v.get<double>();
}

// j[key] as exactly N numbers, each as read_finite; `what` says what they are ("LPS mm").
template <std::size_t N>
std::optional<std::array<double, N>> read_numbers(const nlohmann::json& j, const char* key,
                                                  double lo, double hi, const char* what,
                                                  const std::string& reason = "") {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_array() || it->size() != N)
    throw ProtocolError(key,
                        "must be an array of " + std::to_string(N) + " numbers (" + what + ")");
  std::array<double, N> v{};
  for (std::size_t k = 0; k < N; ++k)
    v[k] = read_finite((*it)[k], std::string(key) + "[" + std::to_string(k) + "]", lo, hi, reason);
  return v;
}

// f(j[key]) for an object field, its errors named "key.field"; nullopt when absent.
template <class F>
auto read_object(const nlohmann::json& j, const char* key, F f) -> std::optional<decltype(f(j))> {
  auto it = j.find(key);
  if (it == j.end()) return std::nullopt;
  if (!it->is_object()) throw ProtocolError(key, "must be a JSON object");
  try {
    return f(*it);
  } catch (const ProtocolError& e) {
    throw ProtocolError(std::string(key) + "." + e.field(), e.reason());
  }
}

// A flag's or a config value's text as a number: all of it, finite; nullopt otherwise.
inline std::optional<double> finite_number(const std::string& text) {
  if (text.empty()) return std::nullopt;
  std::size_t used = 0;
  double v = 0;
  try {
    v = std::stod(text, &used);
  } catch (const std::exception&) {  // not a number, or beyond double
    return std::nullopt;
  }
  if (used != text.size() || !std::isfinite(v)) return std::nullopt;
  return v;
}

// Throws ProtocolError(key, "'text' is not a finite number").
inline double parse_number(const std::string& key, const std::string& text) {
  if (auto v = finite_number(text)) return *v;
  throw ProtocolError(key, "'" + text + "' is not a finite number");
}

// Exactly `count` finite numbers, split at any of `seps` ("1,2,3", "512x512"; "" for one).
inline std::vector<double> parse_numbers(const std::string& key, const std::string& text,
                                         const std::string& seps, std::size_t count) {
  std::vector<double> out;
  std::size_t from = 0;
  while (true) {
    const std::size_t to = text.find_first_of(seps, from);
    const auto v = finite_number(text.substr(from, to == std::string::npos ? to : to - from));
    if (!v)
      throw ProtocolError(key,
                          "'" + text + "' is not " + std::to_string(count) + " finite numbers");
    out.push_back(*v);
    if (to == std::string::npos) break;
    from = to + 1;
  }
  if (out.size() != count)
    throw ProtocolError(key, "expected " + std::to_string(count) + " numbers, got '" + text + "'");
  return out;
}

}  // namespace fluoro::protocol
