// Command-line parsing for `fluoro`: flags to typed values, errors naming the flag.
#pragma once

#include <map>
#include <optional>
#include <string>
#include <vector>

#include <glm/glm.hpp>

namespace fluoro::cli {

class Options {
 public:
  // argv after the sub-command. Flags take one value except those in `switches`.
  Options(const std::vector<std::string>& args, const std::vector<std::string>& switches);

  bool has(const std::string& flag) const { return values_.count(flag) > 0; }
  std::optional<std::string> str(const std::string& flag) const;
  std::optional<double> number(const std::string& flag) const;  // finite, else throws
  std::optional<int> integer(const std::string& flag) const;
  std::optional<glm::dvec3> vec3(const std::string& flag) const;  // X,Y,Z
  std::optional<glm::dvec2> pair(const std::string& flag) const;  // WxH or A,B
  const std::vector<std::string>& positional() const { return positional_; }
  // Throws naming the first flag that is not in `known`.
  void allow_only(const std::vector<std::string>& known) const;

 private:
  std::map<std::string, std::string> values_;
  std::vector<std::string> positional_;
};

}  // namespace fluoro::cli
