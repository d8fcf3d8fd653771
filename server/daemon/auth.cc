#include "server/daemon/auth.h"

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
  const std::string prefix = "Bearer ";
  if (header.compare(0, prefix.size(), prefix) != 0) return false;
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
