// Check macros that throw limner::Error carrying the source location, in the
// style of COLMAP's THROW_CHECK: callers catch one type and print one line.
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>

namespace limner {

// Every user-facing failure (bad input, I/O, invalid option) is an Error whose
// what() names the problem; the CLI prints it and exits non-zero.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message) : std::runtime_error(message) {}
};

// "NaN", "inf" or "-inf": the names users search for, where iostreams
// print "nan" or "-nan" depending on the platform.
inline std::string NonFiniteName(double v) {
  if (v != v) return "NaN";
  return v > 0 ? "inf" : "-inf";
}

namespace internal {
[[noreturn]] void ThrowCheckFailure(const char* file, int line, const char* expr,
                                    const std::string& message);
}  // namespace internal

}  // namespace limner

// LIMNER_CHECK(cond) << "context"; is not possible with exceptions without a
// temporary, so the message is a stream expression passed as a second argument.
#define LIMNER_CHECK(cond, msg)                                          \
  do {                                                                   \
    if (!(cond)) {                                                       \
      std::ostringstream limner_check_stream_;                           \
      limner_check_stream_ << msg;                                       \
      ::limner::internal::ThrowCheckFailure(__FILE__, __LINE__, #cond,   \
                                            limner_check_stream_.str()); \
    }                                                                    \
  } while (false)

// For input errors the message alone matters to users (it names file, line or
// byte offset); the source location is kept for developers at the end.
#define LIMNER_THROW(msg)                                              \
  do {                                                                 \
    std::ostringstream limner_check_stream_;                           \
    limner_check_stream_ << msg;                                       \
    ::limner::internal::ThrowCheckFailure(__FILE__, __LINE__, nullptr, \
                                          limner_check_stream_.str()); \
  } while (false)
