#include "server/daemon/auth.h"

#include <cctype>
#include <fstream>

#include "engine/core/check.h"

namespace limner::daemon {
namespace {

std::string Trim(const std::string& s) {
  const size_t b = s.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) return "";
  const size_t e = s.find_last_not_of(" \t\r\n");
  return s.substr(b, e - b + 1);
}

}  // namespace

std::string LoadToken(const std::string& path) {
  std::ifstream in(path);
  LIMNER_CHECK(in.good(), path << ": cannot read the token file");
  std::string line;
  std::getline(in, line);
  const std::string token = Trim(line);
  LIMNER_CHECK(!token.empty(), path << ": the token file's first line is empty");
  return token;
}

bool BearerMatches(const std::string& header, const std::string& token) {
  // The scheme name is case-insensitive (RFC 9110 11.1); the token is not.
  const std::string prefix = "bearer ";
  if (header.size() < prefix.size()) return false;
  for (size_t i = 0; i < prefix.size(); ++i)
    if (std::tolower(static_cast<unsigned char>(header[i])) != prefix[i]) return false;
  const std::string given = Trim(header.substr(prefix.size()));
  unsigned diff = given.size() ^ token.size();
  for (size_t i = 0; i < token.size(); ++i)
    diff |= static_cast<unsigned char>(token[i]) ^
            static_cast<unsigned char>(i < given.size() ? given[i] : 0);
  return diff == 0;
}

bool ChangesState(const std::string& method) {
  return method == "POST" || method == "PUT" || method == "DELETE" || method == "PATCH";
}

}  // namespace limner::daemon
