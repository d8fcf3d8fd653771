#include "storage/errors.h"

#include <regex>

namespace limner::storage {

std::string UserMessage(const std::string& what) {
  static const std::regex location(R"( \[[A-Za-z0-9_.+-]+:\d+\]$)");
  static const std::regex check(R"( \(check failed: .*\)$)");
  return std::regex_replace(std::regex_replace(what, location, ""), check, "");
}

}  // namespace limner::storage
