// Error kinds the server maps to HTTP statuses. limner::Error itself means
// bad input (400); these refine it.
#pragma once

#include <stdexcept>
#include <string>

#include "engine/core/check.h"

namespace limner::storage {

class NotFound : public Error {  // 404: unknown session, image, point
 public:
  using Error::Error;
};

class Conflict : public Error {  // 409: the session's state forbids this now
 public:
  using Error::Error;
};

// Not derived from limner::Error: a failure of ours, not of the input, so
// its text (paths, SQL) is logged but never sent to clients.
class InternalError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace limner::storage

namespace limner::storage {

// Engine messages end with the source location and sometimes the failed
// expression, for developers; clients get the part that names their input.
std::string UserMessage(const std::string& what);

}  // namespace limner::storage
