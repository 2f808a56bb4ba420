#include "auth.h"

#include <sys/random.h>

#include <algorithm>
#include <cctype>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include <nlohmann/json.hpp>

namespace fluoro::server {
namespace {

std::string lower(std::string_view s) {
  std::string out(s);
  std::transform(out.begin(), out.end(), out.begin(),
                 [](unsigned char c) { return char(std::tolower(c)); });
  return out;
}

std::string trim(std::string_view s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.front()))) s.remove_prefix(1);
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.remove_suffix(1);
  return std::string(s);
}

// Tokens travel in headers and query strings: printable ASCII without spaces, long enough not
// to be guessed.
void check_token(const std::string& t, const std::string& where) {
  if (t.size() < 16 || t.size() > 512)
    throw std::invalid_argument(where + ": a token must be 16 to 512 characters (got " +
                                std::to_string(t.size()) + ")");
  for (unsigned char c : t)
    if (c <= 0x20 || c >= 0x7F || c == '&' || c == '%' || c == '+')
      throw std::invalid_argument(
          where + ": a token may hold printable ASCII only (no spaces, '&', '%', '+')");
}

bool equal_constant_time(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;  // a token's length is no secret worth keeping
  unsigned char diff = 0;
  for (std::size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

}  // namespace

TokenStore TokenStore::from_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::invalid_argument("auth-token-file: cannot read " + path);
  std::ostringstream text;
  text << in.rdbuf();
  try {
    return from_text(text.str());
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument("auth-token-file " + path + ": " + e.what());
  }
}

TokenStore TokenStore::from_text(const std::string& text) {
  TokenStore s;
  const std::string t = trim(text);
  if (!t.empty() && t.front() == '{') {
    nlohmann::json j;
    try {
      j = nlohmann::json::parse(t);
    } catch (const nlohmann::json::exception& e) {
      throw std::invalid_argument(std::string("malformed JSON: ") + e.what());
    }
    if (!j.contains("tokens") || !j["tokens"].is_array())
      throw std::invalid_argument("expected {\"tokens\": [...]}");
    int k = 0;
    for (const auto& e : j["tokens"]) {
      const std::string where = "tokens[" + std::to_string(k++) + "]";
      if (!e.is_object() || !e.contains("token") || !e["token"].is_string() ||
          !e.contains("name") || !e["name"].is_string() || e["name"].get<std::string>().empty())
        throw std::invalid_argument(where + ": needs a string name and token");
      Entry x;
      x.token = e["token"].get<std::string>();
      x.who.name = e["name"].get<std::string>();
      const std::string role = e.value("role", std::string("trainee"));
      if (role == "operator")
        x.who.role = Role::operator_;
      else if (role == "trainee")
        x.who.role = Role::trainee;
      else
        throw std::invalid_argument(where + ": role must be operator or trainee (got '" + role +
                                    "')");
      check_token(x.token, where);
      for (const auto& o : s.tokens_)
        if (o.token == x.token || o.who.name == x.who.name)
          throw std::invalid_argument(where + ": a name or token given twice");
      s.tokens_.push_back(std::move(x));
    }
  } else {
    std::istringstream lines(text);
    std::string line;
    int n = 0;
    while (std::getline(lines, line)) {
      ++n;
      const std::string tok = trim(line);
      if (tok.empty() || tok.front() == '#') continue;
      check_token(tok, "line " + std::to_string(n));
      s.tokens_.push_back(
          {tok, {"token-" + std::to_string(s.tokens_.size() + 1), Role::operator_}});
    }
  }
  if (s.tokens_.empty())
    throw std::invalid_argument("no token in the file (an empty file would leave the server open)");
  return s;
}

std::optional<Principal> TokenStore::authenticate(std::string_view token) const {
  if (open()) return Principal{};
  std::optional<Principal> found;
  for (const auto& e : tokens_)  // every entry compared, so the time does not tell which matched
    if (equal_constant_time(token, e.token) && !found) found = e.who;
  return found;
}

std::string bearer_token(std::string_view h) {
  if (h.size() < 7 || lower(h.substr(0, 7)) != "bearer ") return "";
  return trim(h.substr(7));
}

std::string host_name(std::string_view host) {
  std::string h = lower(trim(host));
  if (!h.empty() && h.front() == '[') {
    const auto end = h.find(']');
    return end == std::string::npos ? h : h.substr(1, end - 1);
  }
  const auto colon = h.find(':');
  if (colon != std::string::npos && h.find(':', colon + 1) == std::string::npos) h.resize(colon);
  return h;
}

bool host_allowed(std::string_view host, const std::vector<std::string>& allowed,
                  bool loopback_bind) {
  const std::string name = host_name(host);
  if (name.empty())
    return true;  // HTTP/1.0 without Host: no browser sends that (rebinding needs a name)
  if (!allowed.empty())
    return std::any_of(allowed.begin(), allowed.end(),
                       [&](const std::string& a) { return lower(a) == name; });
  if (!loopback_bind) return true;
  return name == "localhost" || name == "127.0.0.1" || name == "::1" ||
         name.ends_with(".localhost");
}

bool origin_allowed(std::string_view origin, std::string_view host, std::string_view scheme,
                    const std::vector<std::string>& allowed) {
  if (origin.empty()) return true;
  const std::string o = lower(trim(origin));
  if (!allowed.empty())
    return std::any_of(allowed.begin(), allowed.end(),
                       [&](const std::string& a) { return lower(a) == o; });
  return o == std::string(scheme) + "://" + lower(trim(host));
}

std::string random_hex128() {
  unsigned char b[16];
  std::size_t got = 0;
  while (got < sizeof b) {
    const ssize_t n = ::getrandom(b + got, sizeof b - got, 0);
    if (n < 0) throw std::runtime_error("getrandom failed");
    got += std::size_t(n);
  }
  static const char* hex = "0123456789abcdef";
  std::string s;
  for (unsigned char c : b) {
    s += hex[c >> 4];
    s += hex[c & 15];
  }
  return s;
}

}  // namespace fluoro::server
