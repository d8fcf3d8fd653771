#include "engine/core/check.h"

#include <cstring>

namespace limner::internal {

void ThrowCheckFailure(const char* file, int line, const char* expr, const std::string& message) {
  const char* base = std::strrchr(file, '/');
  std::ostringstream out;
  out << message;
  if (expr != nullptr) out << " (check failed: " << expr << ")";
  out << " [" << (base ? base + 1 : file) << ":" << line << "]";
  throw Error(out.str());
}

}  // namespace limner::internal
