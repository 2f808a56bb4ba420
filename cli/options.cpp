#include "options.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "fluoro/protocol/fields.h"

namespace fluoro::cli {

Options::Options(const std::vector<std::string>& args, const std::vector<std::string>& switches) {
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (a.rfind("--", 0) != 0) {
      positional_.push_back(a);
      continue;
    }
    const auto eq = a.find('=');
    if (eq != std::string::npos) {
      values_[a.substr(0, eq)] = a.substr(eq + 1);
    } else if (std::find(switches.begin(), switches.end(), a) != switches.end()) {
      values_[a] = "";
    } else {
      if (i + 1 >= args.size()) throw std::invalid_argument(a + ": missing value");
      values_[a] = args[++i];
    }
  }
}

std::optional<std::string> Options::str(const std::string& f) const {
  auto it = values_.find(f);
  if (it == values_.end()) return std::nullopt;
  return it->second;
}

std::optional<double> Options::number(const std::string& f) const {
  auto s = str(f);
  if (!s) return std::nullopt;
  return protocol::parse_numbers(f, *s, "", 1)[0];
}

std::optional<int> Options::integer(const std::string& f) const {
  auto v = number(f);
  if (!v) return std::nullopt;
  if (*v != std::floor(*v) || std::abs(*v) > 1e9)
    throw std::invalid_argument(f + ": must be a whole number");
  return int(*v);
}

std::optional<glm::dvec3> Options::vec3(const std::string& f) const {
  auto s = str(f);
  if (!s) return std::nullopt;
  auto v = protocol::parse_numbers(f, *s, ",x", 3);
  return glm::dvec3(v[0], v[1], v[2]);
}

std::optional<glm::dvec2> Options::pair(const std::string& f) const {
  auto s = str(f);
  if (!s) return std::nullopt;
  auto v = protocol::parse_numbers(f, *s, ",x", 2);
  return glm::dvec2(v[0], v[1]);
}

void Options::allow_only(const std::vector<std::string>& known) const {
  for (const auto& [k, v] : values_)
    if (std::find(known.begin(), known.end(), k) == known.end())
      throw std::invalid_argument("unknown option " + k + " (see --help)");
}

}  // namespace fluoro::cli
