// Errors answered as {"error": {"code", "message"}} with an HTTP status.
#pragma once

#include <stdexcept>
#include <string>

namespace limner::daemon {

class ApiError : public std::runtime_error {
 public:
  ApiError(int status, std::string code, const std::string& message)
      : std::runtime_error(message), status_(status), code_(std::move(code)) {}
  int status() const { return status_; }
  const std::string& code() const { return code_; }

 private:
  int status_;
  std::string code_;
};

// The JSON error document (message escaped).
std::string ErrorJson(const std::string& code, const std::string& message,
                      const std::string& request_id);

// Engine messages end with the source location and sometimes the failed
// expression, for developers; clients get the part that names their input.
std::string ClientMessage(const std::string& what);

}  // namespace limner::daemon
