// Checks that a call throws limner::Error naming what it should: the
// bad-input tests of the point readers assert that an error names the file,
// field and offset.
#pragma once

#include <gtest/gtest.h>

#include <functional>
#include <string>
#include <vector>

#include "engine/core/check.h"

namespace limner::testing {

// Every needle is somewhere in the message.
inline void ExpectErrorContains(const std::function<void()>& fn,
                                const std::vector<std::string>& needles) {
  try {
    fn();
    ADD_FAILURE() << "no limner::Error thrown; expected one mentioning '" << needles[0] << "'";
  } catch (const Error& e) {
    const std::string message = e.what();
    for (const std::string& needle : needles) {
      EXPECT_NE(message.find(needle), std::string::npos)
          << "message lacks '" << needle << "': " << message;
    }
  }
}

// ... and the message starts with the first (the file's path).
inline void ExpectErrorStartsWith(const std::function<void()>& fn,
                                  const std::vector<std::string>& needles) {
  ExpectErrorContains(fn, needles);
  try {
    fn();
  } catch (const Error& e) {
    const std::string message = e.what();
    EXPECT_EQ(message.rfind(needles[0], 0), 0u)
        << "message does not start with " << needles[0] << ": " << message;
  }
}

}  // namespace limner::testing
