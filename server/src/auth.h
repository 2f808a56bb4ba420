// Who may do what (docs/SECURITY.md): bearer tokens with roles, the Origin and Host checks
// that keep other web pages and DNS rebinding out, and unguessable ids. No network here: the
// checks are plain functions of header values, so they are unit-tested and fuzzed directly.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace fluoro::server {

enum class Role { trainee, operator_ };  // operator: volumes, and every session

struct Principal {
  std::string name;  // the token's name; sessions belong to it ("" when the server is open)
  Role role = Role::operator_;
  bool may_see(const std::string& owner) const { return role == Role::operator_ || owner == name; }
};

// The tokens of --auth-token-file. Text: one token per line (each an operator, named
// "token-N"; blank lines and '#' comments skipped). JSON: {"tokens": [{"name", "token",
// "role"}]}. Throws std::invalid_argument naming the line or entry.
class TokenStore {
 public:
  TokenStore() = default;  // open: everyone is an operator
  static TokenStore from_file(const std::string& path);
  static TokenStore from_text(const std::string& text);
  bool open() const { return tokens_.empty(); }
  std::size_t size() const { return tokens_.size(); }
  // The principal a token names (compared in constant time); nullopt for none or a wrong one.
  std::optional<Principal> authenticate(std::string_view token) const;

 private:
  struct Entry {
    std::string token;
    Principal who;
  };
  std::vector<Entry> tokens_;
};

// "Bearer T" -> T; "" when the header is absent or another scheme.
std::string bearer_token(std::string_view authorization);

// The Host header's name without its port ("[::1]:8080" -> "::1"), lower-case.
std::string host_name(std::string_view host);

// Whether the Host header names this server: in `allowed` when given, otherwise (bound to
// loopback) a loopback name; any name when bound elsewhere with no list (tokens guard it).
// No Host at all (HTTP/1.0 probes) passes: a browser always sends one.
bool host_allowed(std::string_view host, const std::vector<std::string>& allowed,
                  bool loopback_bind);

// Whether a request's Origin may change state: none (curl, native clients) or the server's
// own origin (scheme://Host) or one in `allowed`. "null" and every other origin may not.
bool origin_allowed(std::string_view origin, std::string_view host, std::string_view scheme,
                    const std::vector<std::string>& allowed);

// 128 random bits from the kernel (getrandom), as 32 hex digits.
std::string random_hex128();

}  // namespace fluoro::server
