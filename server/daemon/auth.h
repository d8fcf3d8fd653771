// Bearer-token check for state-changing requests (--token-file).
#pragma once

#include <string>

namespace limner::daemon {

// The token is the file's first line without surrounding whitespace; throws
// limner::Error when the file is unreadable or the token empty.
std::string LoadToken(const std::string& path);

// Compares in constant time so response timing does not reveal a prefix.
bool BearerMatches(const std::string& authorization_header, const std::string& token);

bool ChangesState(const std::string& method);

}  // namespace limner::daemon
